"""What a gravel step's cost scales with: the allocated length of its pair lists
(docs/PERFORMANCE.md, T9).

    .venv/bin/python docs/bench/list_length_cost.py [N] [ROUNDS]

The gravel-only dam scene of `jdem bench speed` at N particles flows for 2,000 steps under
each allocation below, and then, in one process and alternating, two programs of 20 scanned
passes are timed on each state (best of 3 calls per round, µs per pass): the gravel-gravel
term alone with its torques and contact history carried (`jdem.bench.speed.carried_forces`)
and the whole step. The allocations:

- ``min_capacity 12``: the scene's default (pair rows of at least 12 slots, a flat pair list
  of at least 3 pairs per row);
- ``min_capacity 4``: ``neighbor.min_capacity = 4`` (rows of 1.5 x the fullest row, at
  least 4; a flat list of at least 1 pair per row);
- ``rows 5, flat 3/row`` and ``rows 12, flat 1/row``: one of the two changed at a time. These
  two replace the allocation rules ``jdem.neighbors._pair_width`` and ``_flat_capacity`` for
  the experiment; jdem has no public setting for them separately.
"""

import dataclasses
import math
import os
import sys
import time

import jax

import jdem
from jdem import neighbors
from jdem.bench.scaled import scaled_scene
from jdem.bench.speed import SCENES, carried_forces
from jdem.forces import make_force_fn
from jdem.integrate import compiled_rollout, make_step

N = int(sys.argv[1]) if len(sys.argv) > 1 else 5000
ROUNDS = int(sys.argv[2]) if len(sys.argv) > 2 else 4
PASSES = 20
PAIR_WIDTH, FLAT_CAPACITY = neighbors._pair_width, neighbors._flat_capacity


def allocation_rules(rows: int | None, flat_per_row: int | None):
    """Pair-row width at least ``rows``, flat list at least ``flat_per_row`` per row (None:
    jdem's rule)."""
    neighbors._pair_width = PAIR_WIDTH
    neighbors._flat_capacity = FLAT_CAPACITY
    if rows is not None:
        neighbors._pair_width = lambda occupancy, system: max(
            math.ceil(system.capacity_multiplier * occupancy), rows
        )
    if flat_per_row is not None:
        neighbors._flat_capacity = lambda count, n_rows, width, system: min(
            max(math.ceil(system.capacity_multiplier * count), n_rows * flat_per_row),
            n_rows * width,
        )


CASES = {
    "min_capacity 12": (12, None, None),
    "min_capacity 4": (4, None, None),
    "rows 5, flat 3/row": (12, 5, None),
    "rows 12, flat 1/row": (12, None, 1),
}

programs = {}
for name, (min_capacity, rows, flat) in CASES.items():
    allocation_rules(rows, flat)
    cfg = scaled_scene(
        N, SCENES["gravel"], "float32", output_stride=20, neighbor={"min_capacity": min_capacity}
    )
    scene = jdem.load_scene(cfg)
    system, params = scene.system, scene.params
    state, _ = compiled_rollout(system, 100)(scene.state, params)  # 100 frames of 20 steps
    assert not bool(neighbors.overflowed(state.nbrs)), name
    gg = dataclasses.replace(system, terms=system.terms - {"gravel-wall", "gravel-pillar"})
    step = make_step(system)

    def steps(s, step=step, params=params):
        return jax.lax.scan(lambda c, _: (step(c, params), None), s, None, length=PASSES)[0]

    rows_shape, flat_shape = state.nbrs["gg"].idx.shape, state.nbrs["gg"].pairs.shape[1]
    print(f"{name}: pair rows {rows_shape}, flat list {flat_shape}", flush=True)
    for what, fn in (
        ("gravel-gravel", carried_forces(make_force_fn(gg), params, PASSES)),
        ("step", steps),
    ):
        programs[f"{name}: {what}"] = (jax.jit(fn).lower(state).compile(), state)
allocation_rules(None, None)

best = dict.fromkeys(programs, float("inf"))
for _ in range(ROUNDS):
    for key, (fn, state) in programs.items():
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(state))
            best[key] = min(best[key], time.perf_counter() - t0)
print(f"gravel N={N}, float32, {os.cpu_count()} cpus, load {os.getloadavg()[0]:.1f}")
for key, seconds in best.items():
    print(f"  {key:40s} {seconds / PASSES * 1e6:7.0f} us")
