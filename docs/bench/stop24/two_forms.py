"""Tree against VARIANT (a module with ``use(on)``) timed two ways in one process, alternating
ROUNDS times: a scan of speed.FRAMES x stride make_step steps, and the compiled rollout of
speed.FRAMES frames that `jdem bench speed` and docs/bench/stop23/rollout_pairs.py time (T16).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop24 \
        python docs/bench/stop24/two_forms.py gravel 5000 blocks_off box 6

The fourth argument is "box" (no pillars) or anything else. Prints µs per step, min / median.
"""

import importlib
import statistics
import sys
import time

import jax

import jdem
from jdem import integrate
from jdem.bench import speed
from jdem.integrate import make_step

SCENE, N, VAR = sys.argv[1], int(sys.argv[2]), sys.argv[3]
extra = {"no_pillars": True} if "box" in sys.argv[4:] else {}
variant = importlib.import_module(VAR)
scene, _ = speed.build({"scene": SCENE, "n": N, "precision": "float32", "steps": 200, **extra})
system, params = scene.system, scene.params
warm, _ = jdem.compiled_rollout(system, speed.FRAMES)(scene.state, params)
steps = speed.FRAMES * system.stride
progs = {}
for name, on in (("tree", False), ("variant", True)):
    variant.use(on)
    for f in vars(integrate).values():
        if hasattr(f, "cache_clear"):
            f.cache_clear()
    step = make_step(system)
    progs[("scan", name)] = (
        jax.jit(
            lambda s, step=step: jax.lax.scan(
                lambda c, _: (step(c, params), None), s, None, length=steps
            )[0]
        )
        .lower(warm)
        .compile()
    )
    progs[("rollout", name)] = (
        jdem.compiled_rollout(system, speed.FRAMES).lower(warm, params).compile()
    )
variant.use(False)
t = {k: [] for k in progs}
for _ in range(int(sys.argv[5]) if len(sys.argv) > 5 else 6):
    for k, p in progs.items():
        args = (warm,) if k[0] == "scan" else (warm, params)
        t0 = time.perf_counter()
        jax.block_until_ready(p(*args))
        t[k].append((time.perf_counter() - t0) / steps * 1e6)
for form in ("scan", "rollout"):
    a, b = t[(form, "tree")], t[(form, "variant")]
    print(
        f"{SCENE} {N} {form}: tree {min(a):.0f}/{statistics.median(a):.0f}, "
        f"variant {min(b):.0f}/{statistics.median(b):.0f} us/step; "
        f"variant/tree {statistics.median(b) / statistics.median(a):.3f}"
    )
