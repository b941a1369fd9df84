"""Kernel time per step of the K-member vmapped seed batch, by kernel (20 scanned steps), and
its optimized HLO in $PWD/ens_hlo.txt (docs/PERFORMANCE.md T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python trace_ens.py 8
"""

import collections
import glob
import gzip
import json
import os
import re
import shutil
import sys
import time

import jax

import jdem
from jdem import checked
from jdem.bench.ensemble import member_configs
from jdem.bench.speed import build
from jdem.integrate import ENSEMBLE_AXIS, compiled_ensemble_rollout, make_step

K = int(sys.argv[1])
P = 20
scene, cfg = build({"scene": "seed", "n": 570, "precision": "float32", "steps": 1000})
system = scene.system
scenes = [jdem.load_scene(c) for c in member_configs(cfg, K)]
states = checked.stack([s.state for s in scenes], system)
params = scene.params
(states, _), states, _ = checked.call(
    lambda s: jax.block_until_ready(compiled_ensemble_rollout(system, 50)(s, params)),
    states,
    system,
)
step = make_step(system, axis_name=ENSEMBLE_AXIS)
vstep = jax.vmap(lambda s: step(s, params), axis_name=ENSEMBLE_AXIS)
f = jax.jit(lambda s: jax.lax.scan(lambda c, _: (vstep(c), None), s, None, length=P)[0])
c = f.lower(states).compile()
txt = c.as_text()
kind = {}
for m in re.finditer(
    r"^\s*%?([\w.\-]+) = (\(?[a-z0-9]+\[[^=]*?)\s"
    r"(fusion|copy|scatter|gather|custom-call|sort|reduce)\(",
    txt,
    re.M,
):
    kind[m.group(1)] = (re.sub(r"\{.*", "", m.group(2))[:40], m.group(3))
for _ in range(3):
    jax.block_until_ready(c(states))
t0 = time.perf_counter()
jax.block_until_ready(c(states))
print("us/step", (time.perf_counter() - t0) / P * 1e6)
d = os.path.abspath("tr_ens")
shutil.rmtree(d, ignore_errors=True)
jax.profiler.start_trace(d)
jax.block_until_ready(c(states))
jax.profiler.stop_trace()
ev = json.load(gzip.open(glob.glob(d + "/**/*.trace.json.gz", recursive=True)[0]))["traceEvents"]
byname = collections.Counter()
for e in ev:
    if e.get("ph") == "X" and e.get("name") in kind:
        byname[e["name"]] += e["dur"] / P
print("kernels", round(sum(byname.values())))
for n, t in byname.most_common(25):
    print(f"{t:8.1f} {n:40s} {kind[n]}")
open("ens_hlo.txt", "w").write(txt)
