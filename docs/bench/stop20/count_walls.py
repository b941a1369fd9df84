"""Planes touched per particle (of the flume's 5) after 0, 2,000, 4,000, 6,000 steps."""

import sys
import numpy as np, jax
from jdem.bench import speed
from jdem.integrate import compiled_rollout
from jdem.geometry import plane_distance
for sc, n, extra in [("gravel", 5000, {"no_pillars": True}), ("gravel", 570, {}), ("seed", 570, {})]:
    scene, _ = speed.build({"scene": sc, "n": n, "precision": "float32", "steps": 200, **extra})
    s = scene.system
    st = scene.state
    for frames in (0, 100, 200, 500):
        if frames:
            st, _ = compiled_rollout(s, 100)(st, scene.params)
        x = np.asarray(st.position); r = np.asarray(st.particles.radius)
        gap, _ = plane_distance(st.position, s.planes); gap = np.asarray(gap)
        ng = s.n_gravel
        t = gap < r[:, None]
        print(sc, n, "step", int(st.step), "planes", len(s.planes), "gravel touching per particle %.2f" % t[:ng].sum(1).mean(),
              "water %.2f" % (t[ng:].sum(1).mean() if s.n_water else 0), "max per plane", t.sum(0).tolist())
