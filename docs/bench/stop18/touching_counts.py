"""How many listed contacts of the gravel dam scene touch (docs/PERFORMANCE.md, T9): every
FRAMES x 20 steps, the flat gravel-gravel list's length, its listed pairs and the touching ones,
and the touching wall and pillar slots; then the seed scene's list fill over its full run.

    python docs/bench/stop18/touching_counts.py [N] [STEPS]
"""

import sys

import numpy as np

import jdem
from jdem.bench import speed
from jdem.forces import pillar_grids
from jdem.geometry import pillar_distance, plane_distance
from jdem.integrate import compiled_rollout

N = int(sys.argv[1]) if len(sys.argv) > 1 else 5000
STEPS = int(sys.argv[2]) if len(sys.argv) > 2 else 2000


def touching_pairs(cl, x, r, pad):
    i, j, _ = np.asarray(cl.pairs)
    listed = j < pad
    d = np.linalg.norm(x[i[listed]] - x[j[listed]], axis=1)
    return int(listed.sum()), int((r[i[listed]] + r[j[listed]] - d > 0).sum())


scene, _ = speed.build({"scene": "gravel", "n": N, "precision": "float32", "steps": 200})
system, params = scene.system, scene.params
ng, grid = system.n_gravel, pillar_grids(system).get("gp")
roll, state = compiled_rollout(system, 10), scene.state
while int(state.step) < STEPS:
    state, _ = roll(state, params)
    x, r = np.asarray(state.position[:ng]), np.asarray(state.particles.radius[:ng])
    listed, touching = touching_pairs(state.nbrs["gg"], x, r, ng)
    gap, _ = plane_distance(state.position[:ng], system.planes)
    walls = int((r[:, None] - np.asarray(gap) > 0).sum())
    pillars = 0
    if grid is not None:
        _, gap, _ = pillar_distance(state.position[:ng], grid)
        pillars = int((r[:, None] - np.asarray(gap) > 0).sum())
    print(
        f"step {int(state.step)}: gravel-gravel {touching} touching of {listed} listed in "
        f"{state.nbrs['gg'].pairs.shape[1]} flat slots; walls {walls} of "
        f"{ng * len(system.planes)}; pillars {pillars} of {0 if grid is None else gap.size}",
        flush=True,
    )

seed = jdem.load_scene("sabo_dam_seed")
roll, state = compiled_rollout(seed.system, 10), seed.state
fill = dict.fromkeys(state.nbrs, 0)
while int(state.step) < 113_000:
    state, _ = roll(state, seed.params)
    for name, cl in state.nbrs.items():
        slot = np.asarray(cl.pairs[2])
        fill[name] = max(fill[name], int((slot < cl.idx.size).sum()))
print("seed, full run: most listed pairs / flat length:")
for name, cl in state.nbrs.items():
    print(f"  {name}: {fill[name]} / {cl.pairs.shape[1]}, overflowed {bool(cl.overflow)}")
