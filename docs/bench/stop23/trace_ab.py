"""Kernel time per step by output shape, tree and VARIANT, one process (P scanned steps, env
P, default 20; traces in ./trab_tree and ./trab_variant; T15).

    P=400 PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python trace_ab.py gravel 570 inplace_history

Then trace_only.py prints the trace events one program has more of than the other.
"""

import collections
import importlib
import os
import sys

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import kernels  # noqa: E402

from jdem.bench import speed
from jdem.integrate import compiled_rollout, make_step

SCENE, N, VAR = sys.argv[1], int(sys.argv[2]), sys.argv[3]
extra = {"no_pillars": True} if "box" in sys.argv[4:] else {}
variant = importlib.import_module(VAR)
scene, _ = speed.build({"scene": SCENE, "n": N, "precision": "float32", "steps": 200, **extra})
system, params = scene.system, scene.params
state, _ = compiled_rollout(system, 100)(scene.state, params)
P = int(os.environ.get("P", 20))
res = {}
for name, on in (("tree", False), ("variant", True)):
    variant.use(on)
    step = make_step(system)

    def body(c, _, step=step):
        return step(c, params), None

    f = jax.jit(lambda s, body=body: jax.lax.scan(body, s, None, length=P)[0])
    c = f.lower(state).compile()
    us, times, kinds = kernels.profile(c, state, P, f"trab_{name}")
    g = collections.Counter()
    for k, t in times.items():
        g[" ".join(kinds[k])] += t
    res[name] = (us, g)
    print(name, f"{us:.0f} us/step, kernels {sum(g.values()):.0f}")
keys = sorted(
    set(res["tree"][1]) | set(res["variant"][1]),
    key=lambda k: -abs(res["tree"][1][k] - res["variant"][1][k]),
)
for k in keys[:25]:
    print(f"{res['tree'][1][k]:8.1f} {res['variant'][1][k]:8.1f}  {k}")
