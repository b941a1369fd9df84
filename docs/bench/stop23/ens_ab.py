"""The K-member vmapped seed rollout with jdem.batching's flat batch rule and with JAX's own
(``jax.ops.segment_sum`` under ``vmap``), alternating in one process (docs/PERFORMANCE.md T15).
With docs/bench/stop23/flat_take.patch applied to the tree (flat gathers too, tried and
dropped), RULES=takes compares the gathers' rules alone.

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop23/ens_ab.py K MODE ROUNDS

MODE: ``packings`` (members are jittered packings) or ``params`` (one packing, water
coefficients per member), built as ``jdem bench speed --ensemble K`` builds them. Each round
times the two programs (1,000 steps) in the order flat, jax, jax, flat. Prints µs per member
and step, and the median over rounds of the jax / flat time.
"""

import os
import statistics
import sys
import time

import jax

import jdem
from jdem import checked, forces, integrate
from jdem.bench.ensemble import member_configs, member_params
from jdem.bench.speed import FRAMES, build

K, MODE, ROUNDS = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
scene, cfg = build({"scene": "seed", "n": 570, "precision": "float32", "steps": 1000})
system = scene.system
if MODE == "params":
    states, params = checked.stack([scene.state] * K, system), member_params(scene.params, K)
else:
    members = [jdem.load_scene(c) for c in member_configs(cfg, K)]
    states, params = checked.stack([s.state for s in members], system), scene.params
# flat_take.patch (applied to the tree) adds forces.take, the flat gathers; RULES=takes then
# gives the "jax" program JAX's gathers and the flat sums, RULES=sums the reverse
TAKES = hasattr(forces, "take")
FLAT = (forces.segment_sum, forces.take if TAKES else None)
JAX = (lambda v, i, n: jax.ops.segment_sum(v, i, num_segments=n), lambda a, i: a[i])
RULES = os.environ.get("RULES", "both")
JAX = (JAX[0] if RULES != "takes" else FLAT[0], JAX[1] if RULES != "sums" else FLAT[1])
programs = {}
for name, (sum_fn, take_fn) in {"flat": FLAT, "jax": JAX}.items():
    forces.segment_sum = sum_fn
    if TAKES:
        forces.take = take_fn
    roll = integrate.make_ensemble_rollout(system, FRAMES, batch_params=MODE == "params")
    programs[name] = jax.jit(roll).lower(states, params).compile()
forces.segment_sum = FLAT[0]
warm, _ = jax.block_until_ready(programs["flat"](states, params))
steps = FRAMES * system.stride
times, ratios = {n: [] for n in programs}, []
for _ in range(ROUNDS):
    got = {n: 0.0 for n in programs}
    for name in ("flat", "jax", "jax", "flat"):
        t0 = time.perf_counter()
        jax.block_until_ready(programs[name](warm, params))
        dt = time.perf_counter() - t0
        got[name] += dt
        times[name].append(1e6 * dt / steps / K)
    ratios.append(got["jax"] / got["flat"])
us = {n: round(statistics.median(v), 1) for n, v in times.items()}
print(
    f"K={K} {MODE}: us per member-step (median) {us}; jax / flat per round: median"
    f" {statistics.median(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f})"
)
