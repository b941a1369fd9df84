"""Compile time of the scanned step with the listed and the dense gravel-wall law, in one
process, alternating (docs/PERFORMANCE.md T14).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop22 \
        python compile_ab.py SCENE N ROUNDS [VARIANT]

SCENE N as ``jdem bench speed`` builds them. VARIANT (default ``dense_walls``) is a module
with ``use(on)``. Each round traces, lowers and compiles a fresh ``jax.jit`` of 50 scanned
steps for the tree ("tree") and the variant; prints the seconds of each.
"""

import importlib
import os
import sys
import time

import jax

from jdem.bench import speed
from jdem.integrate import make_step

SCENE, N, ROUNDS = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
variant = importlib.import_module(sys.argv[4] if len(sys.argv) > 4 else "dense_walls")
scene, _ = speed.build({"scene": SCENE, "n": N, "precision": "float32", "steps": 200})
system, params, state = scene.system, scene.params, scene.state
times = {"tree": [], "variant": []}
for _ in range(ROUNDS):
    for name, on in [("tree", False), ("variant", True)]:
        variant.use(on)
        step = make_step(system)

        def steps(s, step=step):
            return jax.lax.scan(lambda c, _: (step(c, params), None), s, None, length=50)[0]

        t0 = time.perf_counter()
        jax.jit(steps).lower(state).compile()
        times[name].append(round(time.perf_counter() - t0, 2))
print(f"{SCENE} N={system.n}: compile s", times, f"load {os.getloadavg()[0]:.1f}")
