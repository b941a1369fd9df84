"""``jdem bench speed``'s timed call for the tree and a variant, alternating in one process
(docs/PERFORMANCE.md T14).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop22 \
        python rollout_ab.py SCENE N STEPS ROUNDS [box] [wide] [VARIANT]

Builds the case as ``jdem bench speed`` does (``--no-pillars`` with ``box``; ``wide``: on
lists twice as wide, as the bench's retry after an overflow has them), compiles the
rollout of the tree and of VARIANT (default ``dense_walls``, a module with ``use(on)``), runs
the tree's once from the initial state (the warm-up that sets the particles moving), then
times ROUNDS alternating calls of both from that state. Prints million particle-steps/s.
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
rest = sys.argv[5:]
box, wide = "box" in rest, "wide" in rest
name = next((a for a in rest if a not in ("box", "wide")), "dense_walls")
variant = importlib.import_module(name)
case = {"scene": SCENE, "n": N, "precision": "float32", "steps": STEPS}
scene, _ = speed.build({**case, **({"no_pillars": True} if box else {})})
system, params = scene.system, scene.params
frames = speed.FRAMES
start = speed.widen(scene, scene.state, 0) if wide else scene.state
programs = {}
for name, on in (("tree", False), ("variant", True)):
    variant.use(on)
    for f in vars(integrate).values():
        if hasattr(f, "cache_clear"):
            f.cache_clear()
    t0 = time.perf_counter()
    programs[name] = jdem.compiled_rollout(system, frames).lower(start, params).compile()
    print(name, f"compile {time.perf_counter() - t0:.2f} s", flush=True)
warm, _ = jax.block_until_ready(programs["tree"](start, params))
steps = frames * system.stride
rates = {name: [] for name in programs}
for _ in range(ROUNDS):
    for name, prog in programs.items():
        t0 = time.perf_counter()
        final, _ = jax.block_until_ready(prog(warm, params))
        rates[name].append(system.n * steps / (time.perf_counter() - t0) / 1e6)
        assert not bool(neighbors.overflowed(final.nbrs)) and int(final.health[0]) == -1, name
summary = {n: (round(max(v), 3), round(statistics.median(v), 3)) for n, v in rates.items()}
label = ("box" if box else "dam") + (" wide" if wide else "")
print(
    f"{SCENE} N={system.n} {label} {steps} steps: M particle-steps/s best / median {summary}"
    f" load {os.getloadavg()[0]:.1f}"
)
