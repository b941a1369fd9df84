"""What a rebuild costs inside the step, in steps (docs/PERFORMANCE.md, T13):

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop21/rebuild_in_step.py N [ROUNDS]

N = 570 is the seed scene, larger N the scaled "mixed" scene of `jdem bench speed` (the seed's
0.75 mm skin). After 200 steps, two programs of K = 10 scanned steps: the plain step, and the
step with its lists marked stale first (every step rebuilds: list search, history remap,
branch). Each round takes the best of 5 calls of each, alternating; prints min and median
[us per step] and (rebuilding - plain) / plain of the medians. Run it on two trees, one
process after the other, to compare them.
"""

import os
import statistics
import sys

import jax

import jdem
from jdem import neighbors
from jdem.bench.common import best_of
from jdem.bench.scaled import scaled_scene
from jdem.integrate import compiled_step, make_step

N = int(sys.argv[1])
ROUNDS = int(sys.argv[2]) if len(sys.argv) > 2 else 8
K = 10
if N == 570:
    scene = jdem.load_scene("sabo_dam_seed")
else:
    scene = jdem.load_scene(scaled_scene(N, "mixed", "float32", neighbor={"skin": 0.00075}))
system, params = scene.system, scene.params
stepped = compiled_step(system)
state = scene.state
for _ in range(200):
    state = stepped(state, params)
step = make_step(system)


def program(forced):
    def body(s, _):
        if forced:
            s = s.replace(nbrs=neighbors.force_rebuild(s.nbrs))
        return step(s, params), None

    return jax.jit(lambda s: jax.lax.scan(body, s, None, length=K)[0]).lower(state).compile()


progs = {"step": program(False), "rebuilding step": program(True)}
res = {n: [] for n in progs}
for _ in range(ROUNDS):
    for n, p in progs.items():
        res[n].append(best_of(lambda p=p: jax.block_until_ready(p(state)), 5)[0] / K * 1e6)
med = {n: statistics.median(v) for n, v in res.items()}
print(
    f"N={system.n} lists {neighbors.sizes(state.nbrs)}: "
    + ", ".join(f"{n} min {min(v):.0f} median {med[n]:.0f} us" for n, v in res.items())
    + f"; rebuild = {(med['rebuilding step'] - med['step']) / med['step']:.2f} steps; "
    f"load {os.getloadavg()[0]:.1f}",
    flush=True,
)
