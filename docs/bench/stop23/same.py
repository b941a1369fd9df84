"""Tree and VARIANT rollouts of FRAMES frames from the same start: bit-identical final states?

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python same.py gravel 570 200 inplace_history
"""

import importlib
import sys

import jax
import numpy as np

import jdem
from jdem.bench import speed

SCENE, N, FR, VAR = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
box = "box" in sys.argv[5:]
scene, _ = speed.build(
    {
        "scene": SCENE,
        "n": N,
        "precision": "float32",
        "steps": 200,
        **({"no_pillars": True} if box else {}),
    }
)
variant = importlib.import_module(VAR)
out = {}
for name, on in (("tree", False), ("variant", True)):
    variant.use(on)
    out[name] = jax.block_until_ready(
        jdem.compiled_rollout(scene.system, FR)(scene.state, scene.params)
    )
a, b = (jax.tree_util.tree_leaves(out[k]) for k in ("tree", "variant"))
bad = [
    i
    for i, (x, y) in enumerate(zip(a, b, strict=True))
    if not np.array_equal(np.asarray(x), np.asarray(y))
]
print(SCENE, N, "steps", int(out["tree"][0].step), "leaves", len(a), "differing", bad)
