"""The K-member vmapped seed rollout with the rebuild's staging gate reduced over the members
(the tree) and with the rebuild's own per-member gate, which ``vmap`` turns into a select
(the stop-22 code), alternating in one process (docs/PERFORMANCE.md T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop23/ens_gate_ab.py K ROUNDS

Members are jittered packings, as ``jdem bench speed --ensemble K`` builds them; each round
times the two programs (1,000 steps) in the order tree, variant, variant, tree.
"""

import statistics
import sys
import time

import jax

import jdem
from jdem import checked, integrate, neighbors
from jdem.bench.ensemble import member_configs
from jdem.bench.speed import FRAMES, build

K, ROUNDS = int(sys.argv[1]), int(sys.argv[2])
scene, cfg = build({"scene": "seed", "n": 570, "precision": "float32", "steps": 1000})
system = scene.system
members = [jdem.load_scene(c) for c in member_configs(cfg, K)]
states, params = checked.stack([s.state for s in members], system), scene.params
REBUILD = neighbors.rebuild
programs = {}
for name, fn in {
    "tree": REBUILD,
    "variant": lambda ls, x, r, s, gate=None: REBUILD(ls, x, r, s),
}.items():
    neighbors.rebuild = fn
    roll = integrate.make_ensemble_rollout(system, FRAMES)
    programs[name] = jax.jit(roll).lower(states, params).compile()
neighbors.rebuild = REBUILD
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
    f"K={K}: us per member-step (median) {us}; variant / tree per round: median"
    f" {statistics.median(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f})"
)
