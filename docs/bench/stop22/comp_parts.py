"""Compile seconds of the step's parts, gravel-wall list on and off (docs/PERFORMANCE.md T14):
the rebuild with and without the "gw" list, and the force function with the listed and the
dense wall law (dense_walls.py).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python comp_parts.py SCENE N
"""
import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import dense_walls

from jdem import neighbors
from jdem.bench import speed
from jdem.forces import make_force_fn

scene, _ = speed.build({"scene": sys.argv[1], "n": int(sys.argv[2]), "precision": "float32", "steps": 200})
system, params, s = scene.system, scene.params, scene.state
def t(f, *a):
    t0 = time.perf_counter(); jax.jit(f).lower(*a).compile(); return round(time.perf_counter() - t0, 2)
for r in range(2):
    nb = s.nbrs
    nb_no = {k: v for k, v in nb.items() if k != "gw"}
    print("rebuild all", t(lambda n: neighbors.rebuild(n, s.position, s.particles.radius, system), nb),
          "rebuild no gw", t(lambda n: neighbors.rebuild(n, s.position, s.particles.radius, system), nb_no))
    res = {}
    for name, on in (("listed", False), ("dense", True)):
        dense_walls.use(on)
        fn = make_force_fn(system)
        res[name] = t(lambda st, fn=fn: fn(st.position, st.velocity, st.omega, st.history, st.nbrs, st.particles, params), s)
    print("forces", res)
