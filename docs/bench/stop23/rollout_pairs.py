"""``jdem bench speed``'s timed call for the tree and a variant, alternating in one process,
with the ratio of each adjacent pair of calls (docs/PERFORMANCE.md T15).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python rollout_pairs.py SCENE N STEPS ROUNDS VARIANT [box] [wide]

As docs/bench/stop22/rollout_ab.py (the case as ``jdem bench speed`` builds it; ``box``:
``--no-pillars``; ``wide``: lists twice as wide), but each round times the two programs in
the order tree, variant, variant, tree (so neither always runs first), and the output adds
the median over rounds of tree rate / variant rate, which the host's drift between rounds
does not move. VARIANT is a module with ``use(on)``. Prints million particle-steps/s.
"""

import importlib
import os
import statistics
import sys
import time

import jax

import jdem
from jdem import integrate, neighbors
from jdem.bench import speed

SCENE, N, STEPS, ROUNDS = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
variant = importlib.import_module(sys.argv[5])
box, wide = "box" in sys.argv[6:], "wide" in sys.argv[6:]
case = {"scene": SCENE, "n": N, "precision": "float32", "steps": STEPS}
scene, _ = speed.build({**case, **({"no_pillars": True} if box else {})})
system, params = scene.system, scene.params
start = speed.widen(scene, scene.state, 0) if wide else scene.state
programs = {}
for name, on in (("tree", False), ("variant", True)):
    variant.use(on)
    for f in vars(integrate).values():
        if hasattr(f, "cache_clear"):
            f.cache_clear()
    t0 = time.perf_counter()
    programs[name] = jdem.compiled_rollout(system, speed.FRAMES).lower(start, params).compile()
    print(name, f"compile {time.perf_counter() - t0:.2f} s", flush=True)
warm, _ = jax.block_until_ready(programs["tree"](start, params))
steps = speed.FRAMES * system.stride


def rate(name):
    t0 = time.perf_counter()
    final, _ = jax.block_until_ready(programs[name](warm, params))
    assert not bool(neighbors.overflowed(final.nbrs)) and int(final.health[0]) == -1, name
    return system.n * steps / (time.perf_counter() - t0) / 1e6


rates, ratios = {"tree": [], "variant": []}, []
for _ in range(ROUNDS):
    got = {name: [] for name in rates}
    for name in ("tree", "variant", "variant", "tree"):
        got[name].append(rate(name))
    for name, r in got.items():
        rates[name] += r
    ratios.append(sum(got["tree"]) / sum(got["variant"]))
summary = {n: (round(max(v), 3), round(statistics.median(v), 3)) for n, v in rates.items()}
label = ("box" if box else "dam") + (" wide" if wide else "")
print(
    f"{SCENE} N={system.n} {label} {steps} steps: M particle-steps/s best / median {summary};"
    f" tree / variant per round: median {statistics.median(ratios):.3f}"
    f" (range {min(ratios):.3f}-{max(ratios):.3f}) load {os.getloadavg()[0]:.1f}"
)
