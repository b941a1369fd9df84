"""Kernel time per step by output shape, tree and VARIANT, one process (P scanned steps, env
P, default 20; traces in ./trab_tree and ./trab_variant; T15).

    P=400 PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python trace_ab.py gravel 570 inplace_history

Then trace_only.py prints the trace events one program has more of than the other.
"""

import collections
import glob
import gzip
import importlib
import json
import os
import re
import shutil
import sys
import time

import jax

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
    txt = c.as_text()
    shape = {}
    for m in re.finditer(
        r"^\s*%?([\w.\-]+) = (\(?[a-z0-9]+\[[^=]*?)\s"
        r"(fusion|copy|scatter|gather|while|conditional|custom-call|sort|reduce)",
        txt,
        re.M,
    ):
        shape[m.group(1)] = re.sub(r"\{.*", "", m.group(2))[:40] + " " + m.group(3)
    for _ in range(3):
        jax.block_until_ready(c(state))
    t0 = time.perf_counter()
    jax.block_until_ready(c(state))
    us = (time.perf_counter() - t0) / P * 1e6
    d = f"trab_{name}"
    shutil.rmtree(d, ignore_errors=True)
    jax.profiler.start_trace(d)
    jax.block_until_ready(c(state))
    jax.profiler.stop_trace()
    ev = json.load(gzip.open(glob.glob(d + "/**/*.trace.json.gz", recursive=True)[0]))[
        "traceEvents"
    ]
    g = collections.Counter()
    for e in ev:
        if e.get("ph") == "X" and e.get("name") in shape:
            g[shape[e["name"]]] += e["dur"] / P
    res[name] = (us, g)
    print(name, f"{us:.0f} us/step, kernels {sum(g.values()):.0f}")
keys = sorted(
    set(res["tree"][1]) | set(res["variant"][1]),
    key=lambda k: -abs(res["tree"][1][k] - res["variant"][1][k]),
)
for k in keys[:25]:
    print(f"{res['tree'][1][k]:8.1f} {res['variant'][1][k]:8.1f}  {k}")
