"""K seed members (different packings) as one vmapped batch against one member, on either tree.

Usage: PYTHONPATH=<tree> python ens_ab.py OUT.json K[,K...] STEPS
The same measurement as jdem.bench.ensemble (members = the seed with jitter seeds 1 + k, ...;
compiled_ensemble_rollout against compiled_rollout of member 0; warm-up call each, then the
two alternate 3 times, median wall) written only against APIs both trees have.
"""

import copy
import json
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jdem
from jdem import checked, neighbors
from jdem.bench.speed import FRAMES, build
from jdem.integrate import compiled_ensemble_rollout

out_path, ks, steps = sys.argv[1], [int(k) for k in sys.argv[2].split(",")], int(sys.argv[3])
case = {"scene": "seed", "n": 570, "precision": "float32", "steps": steps}
scene, cfg = build(case)
system = scene.system
res = {"tree": os.environ.get("PYTHONPATH"), "steps": steps, "cases": []}
for k in ks:
    cfgs = []
    for m in range(k):
        c = copy.deepcopy(cfg)
        for b, block in enumerate(c["particles"]):
            block["seed"] = 1 + m + 1000 * b
        cfgs.append(c)
    scenes = [jdem.load_scene(c) for c in cfgs]
    assert all(s.system == system for s in scenes)
    if hasattr(checked, "stack"):
        states = checked.stack([s.state for s in scenes], system)
    else:
        states = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s.state for s in scenes])
    params = scene.params
    ens_fn = compiled_ensemble_rollout(system, FRAMES)
    one_fn = jdem.compiled_rollout(system, FRAMES)
    single = jax.tree_util.tree_map(lambda a: a[0], states)
    t0 = time.perf_counter()
    ens_c = ens_fn.lower(states, params).compile()
    ce = time.perf_counter() - t0
    t0 = time.perf_counter()
    one_c = one_fn.lower(single, params).compile()
    cs = time.perf_counter() - t0
    # warm-up (and widening, as jdem.run does) of each
    (es, _), states, we = checked.call(
        lambda s: (
            jax.block_until_ready(ens_c(s, params))
            if s is states
            else jax.block_until_ready(jax.jit(ens_fn)(s, params))
        ),
        states,
        system,
    )
    (os_, _), single, ws = checked.call(
        lambda s: (
            jax.block_until_ready(one_c(s, params))
            if s is single
            else jax.block_until_ready(jax.jit(one_fn)(s, params))
        ),
        single,
        system,
    )
    if we or ws:
        ens_c = ens_fn.lower(es, params).compile()
        one_c = one_fn.lower(os_, params).compile()
    walls = {"ensemble": [], "single": []}
    loads = []
    for _ in range(3):
        loads.append(os.getloadavg()[0])
        t0 = time.perf_counter()
        es, _ = jax.block_until_ready(ens_c(es, params))
        walls["ensemble"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        os_, _ = jax.block_until_ready(one_c(os_, params))
        walls["single"].append(time.perf_counter() - t0)
    over = bool(np.any(np.asarray(neighbors.overflowed(es.nbrs)))) or bool(
        np.any(np.asarray(neighbors.overflowed(os_.nbrs)))
    )
    me, ms = statistics.median(walls["ensemble"]), statistics.median(walls["single"])
    row = {
        "K": k,
        "compile_ensemble_s": ce,
        "compile_single_s": cs,
        "walls": walls,
        "single_us_per_step": 1e6 * ms / steps,
        "ensemble_us_per_step_per_member": 1e6 * me / steps / k,
        "per_member_gain": k * ms / me,
        "widened": [we, ws],
        "overflow_in_timed_calls": over,
        "loadavg": loads,
    }
    print(row, flush=True)
    res["cases"].append(row)
    json.dump(res, open(out_path, "w"), indent=1)
