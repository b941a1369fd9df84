"""The seed's gravel-gravel search at N: the cell search against the brute-force search, each
jitted, alternating, best and median of 30 calls; and whether their rows hold the same pairs
(T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop23/gg_search.py 5000 [NAME]
"""

import statistics
import sys
import time

import jax
import numpy as np

import jdem
from jdem import neighbors
from jdem.bench.speed import build

N = int(sys.argv[1])
NAME = sys.argv[2] if len(sys.argv) > 2 else "gg"
scene, _ = build({"scene": "seed", "n": N, "precision": "float32", "steps": 200})
system = scene.system
state, _ = jdem.compiled_rollout(system, 10)(scene.state, scene.params)
x, r, cl = state.position, state.particles.radius, state.nbrs[NAME]
width, cap = cl.idx.shape[1], cl.cell_capacity
fns = {
    "cell": jax.jit(lambda x, r: neighbors.cell_search_pairs(NAME, x, r, width, cap, system)),
    "brute": jax.jit(lambda x, r: neighbors.search_pairs(NAME, x, r, width, system)),
}
rows = {k: jax.block_until_ready(f(x, r)) for k, f in fns.items()}
pad = neighbors.pad_value(NAME, system)


def pairs(idx):
    idx = np.asarray(idx)
    return {(i, j) for i in range(idx.shape[0]) for j in idx[i] if j < pad}


same = pairs(rows["cell"][0]) == pairs(rows["brute"][0])
times = {k: [] for k in fns}
for _ in range(30):
    for k, f in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(x, r))
        times[k].append(1e6 * (time.perf_counter() - t0))
summary = {k: f"{min(v):.0f}/{statistics.median(v):.0f}" for k, v in times.items()}
print(f"N={N} {NAME} rows {cl.idx.shape}: best/median us {summary}; same pairs: {same}")
