"""The gravel-plane list "gw": one column per plane, holding the planes a gravel particle can
touch before the next rebuild; its flat list and its (never updated) candidate list."""

from __future__ import annotations

import math

import jax.numpy as jnp

from jdem.geometry import plane_distance
from jdem.neighbors.search import exclusive_prefix
from jdem.neighbors.species import WALLS, reference_only, species_positions
from jdem.staging import stage
from jdem.system import System


def wall_search(position, radius, system: System):
    """The "gw" rows (n_gravel, planes): plane k in column k where a gravel particle can
    touch it before the next rebuild, gap < r + skin (a particle moves less than skin / 2
    between rebuilds, a plane not at all), else the pad value (the number of planes)."""
    ng, k = system.n_gravel, len(system.planes)
    gap, _ = plane_distance(position[:ng], system.planes)
    near = gap < radius[:ng, None] + system.skin
    return jnp.where(near, jnp.arange(k, dtype=jnp.int32), k)


def wall_pairs(idx, capacity: int, gate=None):
    """The listed entries of "gw" rows ``idx`` (n_gravel, planes) as one list (3, capacity),
    and an overflow flag.

    Entries are (row, plane, slot = row x planes + plane) in row order; the slot indexes the
    dense wall history (n_gravel, planes, 3). Unused entries hold (n_rows, planes, n_rows x
    planes). Each entry's place is its row's start (a running sum over the rows, staged with
    ``gate``: fused into the scatter it is recomputed per entry) plus its rank in the row (an
    unrolled sum over the few planes), then one scatter. Against
    :func:`jdem.neighbors.lists.flat_pairs` on rows compacted first it compiles in 0.8-0.9
    against 1.3-1.5 s.
    """
    n_rows, k = idx.shape
    listed = idx < k
    within, count = exclusive_prefix(listed.astype(jnp.int32))
    (start,) = stage(gate, jnp.cumsum(count) - count)
    target = jnp.where(listed, start[:, None] + within, capacity).reshape(-1)
    every = jnp.arange(n_rows * k, dtype=jnp.int32)
    slot = jnp.full((capacity,), n_rows * k, jnp.int32).at[target].set(every, mode="drop")
    (slot,) = stage(gate, slot)
    used = slot < n_rows * k
    pairs = jnp.stack([jnp.where(used, slot // k, n_rows), jnp.where(used, slot % k, k), slot])
    return pairs, jnp.sum(count) > capacity


def wall_candidates(position, system: System):
    """The "gw" candidate list: every plane for every gravel particle, referenced at
    ``position`` (:func:`jdem.neighbors.species.reference_only`)."""
    k = len(system.planes)
    idx = jnp.broadcast_to(jnp.arange(k, dtype=jnp.int32), (system.n_gravel, k))
    return reference_only(idx, species_positions(WALLS, position, system))


def wall_flat_capacity(count: int, system: System) -> int:
    """Length of the "gw" flat list: capacity_multiplier x ``count`` entries, at least
    capacity_multiplier x n_gravel (a scene that starts off the walls lands on the bed: the
    seed goes from 14 entries to 113 of its 120 particles), at most every entry."""
    ng, k = system.n_gravel, len(system.planes)
    want = math.ceil(system.capacity_multiplier * max(count, ng))
    return max(1, min(want, ng * k))
