"""Compile seconds and call time [us] of ways to build the "gw" flat list on the scaled
gravel scene (docs/PERFORMANCE.md T14), each the best of 200 calls after its compile:

- ``dispatch``: an empty call (the per-call overhead in every other number);
- ``compacted``: rows compacted first (``select_columns``), then ``flat_pairs`` (the first
  version of the list);
- ``one_cumsum``: one running sum over every (particle, plane) entry, one scatter;
- ``nonzero``: ``jnp.nonzero`` with a size;
- ``row_starts``: ``neighbors.wall_pairs`` unstaged (row starts plus in-row ranks);
- ``row_starts_staged``: the same with a gate, as the rebuild calls it (adopted).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python comp_gw.py N
"""

import sys
import time

import jax
import jax.numpy as jnp

from jdem import neighbors
from jdem.bench import speed
from jdem.geometry import plane_distance

case = {"scene": "gravel", "n": int(sys.argv[1]), "precision": "float32", "steps": 200}
scene, _ = speed.build(case)
system, s = scene.system, scene.state
ng, K = system.n_gravel, len(system.planes)
cap = s.nbrs["gw"].pairs.shape[1]
x, r = s.position, s.particles.radius


def near(x, r):
    gap, _ = plane_distance(x[:ng], system.planes)
    return gap < r[:ng, None] + system.skin


def dispatch(x, r):
    return x[0, 0] + 1


def compacted(x, r):
    idx, _ = neighbors.select_columns(neighbors.pack_rows(near(x, r)), K, K)
    return neighbors.flat_pairs(idx, cap, K)


def one_cumsum(x, r):
    flat = near(x, r).reshape(-1)
    rank = jnp.cumsum(flat.astype(jnp.int32)) - 1
    every = jnp.arange(ng * K, dtype=jnp.int32)
    slot = jnp.full((cap,), ng * K, jnp.int32).at[jnp.where(flat, rank, cap)].set(every)
    return slot, rank[-1] + 1 > cap


def nonzero(x, r):
    flat = near(x, r).reshape(-1)
    (slot,) = jnp.nonzero(flat, size=cap, fill_value=ng * K)
    return slot, jnp.sum(flat) > cap


def row_starts(x, r):
    return neighbors.wall_pairs(neighbors.wall_search(x, r, system), cap)


def row_starts_staged(x, r):
    gate = x[0, 0] == x[0, 0]
    return neighbors.wall_pairs(neighbors.wall_search(x, r, system), cap, gate)


def timed(f):
    t0 = time.perf_counter()
    c = jax.jit(f).lower(x, r).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(c(x, r))
    best = float("inf")
    for _ in range(200):
        t0 = time.perf_counter()
        jax.block_until_ready(c(x, r))
        best = min(best, time.perf_counter() - t0)
    return round(compile_s, 2), round(best * 1e6, 1)


variants = (dispatch, compacted, one_cumsum, nonzero, row_starts, row_starts_staged)
print(f"N={system.n} gravel={ng} planes={K} capacity={cap}: (compile s, best us)")
print({f.__name__: timed(f) for f in variants})
