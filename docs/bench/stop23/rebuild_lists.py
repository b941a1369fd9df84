"""The seed rebuild at N by list: neighbors.rebuild on each list alone and on all, jitted,
best and median of 30 calls after a warm-up, on the state after 200 steps (T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop23/rebuild_lists.py 5000
"""

import statistics
import sys
import time

import jax

import jdem
from jdem import neighbors
from jdem.bench.speed import build

N = int(sys.argv[1])
scene, _ = build({"scene": "seed", "n": N, "precision": "float32", "steps": 200})
state, _ = jdem.compiled_rollout(scene.system, 10)(scene.state, scene.params)
x, r, lists = state.position, state.particles.radius, state.nbrs
out = []
for names in [[k] for k in lists] + [list(lists)]:
    sub = {k: lists[k] for k in names}
    f = jax.jit(lambda s, x, r: neighbors.rebuild(s, x, r, scene.system)).lower(sub, x, r)
    f = f.compile()
    jax.block_until_ready(f(sub, x, r))
    times = []
    for _ in range(30):
        t0 = time.perf_counter()
        jax.block_until_ready(f(sub, x, r))
        times.append(1e6 * (time.perf_counter() - t0))
    out.append(f"{'+'.join(names)} {min(times):.0f}/{statistics.median(times):.0f}")
print(f"N={N} rebuild by list, best/median us:", ", ".join(out))
