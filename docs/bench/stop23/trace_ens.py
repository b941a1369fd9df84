"""Kernel time per step of the K-member vmapped seed batch, by kernel (20 scanned steps), and
its optimized HLO in $PWD/ens_hlo.txt (docs/PERFORMANCE.md T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python trace_ens.py 8
"""

import os
import sys

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import kernels  # noqa: E402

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
us, byname, kind = kernels.profile(c, states, P, os.path.abspath("tr_ens"))
print("us/step", us)
print("kernels", round(sum(byname.values())))
for n, t in byname.most_common(25):
    print(f"{t:8.1f} {n:40s} {kind[n]}")
open("ens_hlo.txt", "w").write(c.as_text())
