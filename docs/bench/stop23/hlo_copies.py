"""Copies and broadcasts in the optimized HLO of 20 scanned steps, tree and VARIANT (T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python hlo_copies.py gravel 570 inplace_history
"""

import collections
import importlib
import re
import sys

import jax

from jdem.bench import speed
from jdem.integrate import make_step

SCENE, N, VAR = sys.argv[1], int(sys.argv[2]), sys.argv[3]
extra = {"no_pillars": True} if "box" in sys.argv[4:] else {}
variant = importlib.import_module(VAR)
scene, _ = speed.build({"scene": SCENE, "n": N, "precision": "float32", "steps": 200, **extra})
system, params = scene.system, scene.params
state = scene.state
for name, on in (("tree", False), ("variant", True)):
    variant.use(on)
    step = make_step(system)

    def body(c, _, step=step):
        return step(c, params), None

    f = jax.jit(lambda s, body=body: jax.lax.scan(body, s, None, length=20)[0])
    txt = f.lower(state).compile().as_text()
    open(f"hlo_{name}_{SCENE}{N}.txt", "w").write(txt)
    c = collections.Counter()
    for m in re.finditer(r"= (\S+) (copy|fusion)\(", txt):
        if m.group(2) == "copy":
            c["copy " + m.group(1).split("{")[0]] += 1
    for m in re.finditer(r"%(wrapped_broadcast[.\d]*) = (\S+)", txt):
        c["bcast " + m.group(2).split("{")[0]] += 1
    print(name, sorted(c.items()))
