"""Every leaf of a 4-frame rollout's result, the law on the listed prefix against the whole
lists (staging.WHOLE above every list), compared (T16).

PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop24/same_blocks.py gravel 5000 box
"""

import sys

import jax
import numpy as np

from jdem import integrate, staging
from jdem.bench import speed

scene_name, N, box = sys.argv[1], int(sys.argv[2]), "box" in sys.argv[3:]
scene, _ = speed.build(
    {
        "scene": scene_name,
        "n": N,
        "precision": "float32",
        "steps": 200,
        **({"no_pillars": True} if box else {}),
    }
)
outs = {}
ON = staging.WHOLE
for tag, whole in (("prefix", ON), ("one", 10**9)):
    staging.WHOLE = whole
    f = jax.jit(integrate.make_rollout(scene.system, 4))
    outs[tag] = f(scene.state, scene.params)
staging.WHOLE = ON
la = jax.tree_util.tree_leaves(outs["prefix"])
lb = jax.tree_util.tree_leaves(outs["one"])
diff = [
    float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))
    if np.asarray(a).size
    else 0.0
    for a, b in zip(la, lb, strict=True)
]
print(
    scene_name,
    N,
    "box" if box else "",
    "steps",
    4 * scene.system.stride,
    "leaves",
    len(la),
    "identical:",
    sum(d == 0 for d in diff),
    "max diff",
    max(diff),
)
