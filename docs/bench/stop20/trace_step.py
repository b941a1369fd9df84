"""Kernel trace of 20 scanned steps (jax.profiler, perfetto JSON) and the optimized HLO.

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python trace_step.py SCENE N [box] ; python attrib.py tr_SCENEN

Prints µs per step and call count of the 45 costliest kernels; writes tr_SCENEN/ in the cwd.
"""

import os, sys, time, glob, gzip, json, collections
import jax, jax.numpy as jnp, numpy as np
from jdem.bench import speed
from jdem.integrate import compiled_rollout, make_step
SCENE, N = sys.argv[1], int(sys.argv[2]); extra = {"no_pillars": True} if "box" in sys.argv[3:] else {}
PASSES = 20
scene, _ = speed.build({"scene": SCENE, "n": N, "precision": "float32", "steps": 200, **extra})
system, params = scene.system, scene.params
state, _ = compiled_rollout(system, 100)(scene.state, params)
step = make_step(system)
f = jax.jit(lambda s: jax.lax.scan(lambda c, _: (step(c, params), None), s, None, length=PASSES)[0])
jax.block_until_ready(f(state)); jax.block_until_ready(f(state))
t0=time.perf_counter(); jax.block_until_ready(f(state)); print("us/step", (time.perf_counter()-t0)/PASSES*1e6)
d = os.path.abspath("tr_" + SCENE + str(N))
jax.profiler.start_trace(d, create_perfetto_trace=True)
jax.block_until_ready(f(state))
jax.profiler.stop_trace()
fn = glob.glob(d + "/**/*.trace.json.gz", recursive=True)[0]
ev = json.load(gzip.open(fn))["traceEvents"]
tot = collections.Counter(); cnt = collections.Counter(); tids=collections.Counter()
for e in ev:
    if e.get("ph") == "X" and "dur" in e:
        tot[e["name"]] += e["dur"]; cnt[e["name"]] += 1; tids[e.get("tid")] += e["dur"]
print("threads", tids.most_common(6))
for k, v in tot.most_common(45):
    print(f"{v/PASSES:9.1f} us/step  x{cnt[k]/PASSES:5.1f}  {k[:110]}")
txt = f.lower(state).compile().as_text()
open(d + "/hlo.txt", "w").write(txt)
