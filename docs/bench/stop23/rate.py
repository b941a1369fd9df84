"""Rollout rate of the tree for one case (rollout_ab.py's call, tree only), best / median of
ROUNDS calls; flags.sh runs it under several XLA_FLAGS (T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python rate.py gravel 570 2000 5 [box]
"""

import os
import statistics
import sys
import time

import jax

import jdem
from jdem.bench import speed

SCENE, N, STEPS, ROUNDS = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
box = "box" in sys.argv[5:]
scene, _ = speed.build(
    {
        "scene": SCENE,
        "n": N,
        "precision": "float32",
        "steps": STEPS,
        **({"no_pillars": True} if box else {}),
    }
)
system, params = scene.system, scene.params
t0 = time.perf_counter()
prog = jdem.compiled_rollout(system, speed.FRAMES).lower(scene.state, params).compile()
comp = time.perf_counter() - t0
warm, _ = jax.block_until_ready(prog(scene.state, params))
steps = speed.FRAMES * system.stride
r = []
for _ in range(ROUNDS):
    t0 = time.perf_counter()
    final, _ = jax.block_until_ready(prog(warm, params))
    r.append(system.n * steps / (time.perf_counter() - t0) / 1e6)
print(
    f"{SCENE} {N} {'box' if box else 'dam'} {os.environ.get('XLA_FLAGS', '')[-70:]}:"
    f" best {max(r):.3f} median {statistics.median(r):.3f} compile {comp:.1f}s"
)
