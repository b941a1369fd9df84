"""The K-member vmapped seed rollout of the tree against a VARIANT, alternating in one
process (docs/PERFORMANCE.md T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python docs/bench/stop23/ens_ab.py K MODE ROUNDS [VARIANT]

MODE: ``packings`` (members are jittered packings) or ``params`` (one packing, water
coefficients per member), built as ``jdem bench speed --ensemble K`` builds them. VARIANT is
a module of this folder with ``use(on)``: ``jax_sums`` (default: JAX's batch rule for the
segment sums instead of jdem.batching's flat one), ``jax_takes`` (JAX's gathers instead of
flat ones, on a tree with flat_take.patch applied) or ``own_rebuild_gate`` (the rebuild's
staging gate made from the positions, which ``vmap`` batches, as before stop 23). Each round
times the two programs (1,000 steps) in the order tree, variant, variant, tree. Prints µs
per member and step, and the median over rounds of the variant / tree time.
"""

import importlib
import statistics
import sys
import time

import jax

import jdem
from jdem import checked, integrate
from jdem.bench.ensemble import member_configs, member_params
from jdem.bench.speed import FRAMES, build

K, MODE, ROUNDS = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
variant = importlib.import_module(sys.argv[4] if len(sys.argv) > 4 else "jax_sums")
scene, cfg = build({"scene": "seed", "n": 570, "precision": "float32", "steps": 1000})
system = scene.system
if MODE == "params":
    states, params = checked.stack([scene.state] * K, system), member_params(scene.params, K)
else:
    members = [jdem.load_scene(c) for c in member_configs(cfg, K)]
    states, params = checked.stack([s.state for s in members], system), scene.params
programs = {}
for name, on in (("tree", False), ("variant", True)):
    variant.use(on)
    roll = integrate.make_ensemble_rollout(system, FRAMES, batch_params=MODE == "params")
    programs[name] = jax.jit(roll).lower(states, params).compile()
variant.use(False)
warm, _ = jax.block_until_ready(programs["tree"](states, params))
steps = FRAMES * system.stride
times, ratios = {n: [] for n in programs}, []
for _ in range(ROUNDS):
    got = {n: 0.0 for n in programs}
    for name in ("tree", "variant", "variant", "tree"):
        t0 = time.perf_counter()
        jax.block_until_ready(programs[name](warm, params))
        dt = time.perf_counter() - t0
        got[name] += dt
        times[name].append(1e6 * dt / steps / K)
    ratios.append(got["variant"] / got["tree"])
us = {n: round(statistics.median(v), 1) for n, v in times.items()}
print(
    f"K={K} {MODE} {variant.__name__}: us per member-step (median) {us}; variant / tree per"
    f" round: median {statistics.median(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f})"
)
