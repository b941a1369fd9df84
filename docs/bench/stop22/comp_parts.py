"""Compile seconds of the step's parts, gravel-wall list on and off (docs/PERFORMANCE.md T14):
the rebuild with and without the "gw" list, and the force function with the listed and the
dense wall law (dense_walls.py). Two rounds.

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python comp_parts.py SCENE N
"""

import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import dense_walls  # noqa: E402

from jdem import neighbors  # noqa: E402
from jdem.bench import speed  # noqa: E402
from jdem.forces import make_force_fn  # noqa: E402

case = {"scene": sys.argv[1], "n": int(sys.argv[2]), "precision": "float32", "steps": 200}
scene, _ = speed.build(case)
system, params, s = scene.system, scene.params, scene.state


def compile_s(f, *args):
    t0 = time.perf_counter()
    jax.jit(lambda *a: f(*a)).lower(*args).compile()  # a new function: no cache hit
    return round(time.perf_counter() - t0, 2)


def rebuild(lists):
    return neighbors.rebuild(lists, s.position, s.particles.radius, system)


for _ in range(2):
    without = {k: v for k, v in s.nbrs.items() if k != neighbors.WALLS}
    print("rebuild all", compile_s(rebuild, s.nbrs), "rebuild no gw", compile_s(rebuild, without))
    res = {}
    for name, on in (("listed", False), ("dense", True)):
        dense_walls.use(on)
        fn = make_force_fn(system)

        def forces(st, fn=fn):
            return fn(st.position, st.velocity, st.omega, st.history, st.nbrs, st.particles, params)

        res[name] = compile_s(forces, s)
    print("forces", res)
