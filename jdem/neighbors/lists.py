"""Contact lists: jax-md Verlet candidates, and the half, size-aware pair rows derived from them.

One list per species pair keeps rows narrow: "gg" (gravel rows, gravel partners), "ww" (water
rows, water partners) and "wg" (water rows, gravel partners); and "gw" (gravel rows, the
scene's planes as partners, :func:`jdem.neighbors.walls.wall_search`), so that the gravel-wall
law runs on the (particle, plane) entries that can touch, not on every particle x every plane.
Each is a :class:`ContactList`:

- ``candidates``: a jax-md Dense neighbour list with cutoff = the pair's largest contact
  range (``system.cutoff``) + ``system.skin``: allocated on the host, then only the Verlet
  reference (rebuild when a particle moved more than skin/2); the rows are rebuilt by jdem's
  own searches, brute force on small scenes and a cell search on large ones
  (:func:`rebuild`); "gw" has every plane as a candidate of every gravel particle
  (:func:`jdem.neighbors.walls.wall_candidates`) and the same Verlet reference;
- ``idx``: at each rebuild of the candidates, the pairs that can come into contact before
  the next rebuild are kept, d < r_i + r_j + skin (LAMMPS's size-aware lists), each pair
  once (partner j > i in "gg" and "ww", except that the cell search puts a "ww" pair in
  either row, by its cells, :func:`jdem.neighbors.cells.cell_search_pairs`; "wg" holds each
  water-gravel pair once anyway), compacted into rows of a fixed width (the contact history
  lives in these slots); "gw" rows have one column per plane, holding the plane where
  gap < r + skin (:func:`jdem.neighbors.walls.wall_search`);
- ``pairs``: the same pairs as one flat list (row, partner, slot), in row order, padded to a
  fixed length. Forces are evaluated on this list, so the work per step follows the number of
  pairs, not rows x the fullest row; each pair's force goes to its row particle and, negated,
  to its partner by segment sums, so each pair is computed once and is exactly antisymmetric.

The logs' lists (:data:`jdem.neighbors.species.LOG_LISTS`) are built the same way, by brute
force, on the points of :func:`jdem.neighbors.species.with_log_spheres`: "lg" and "ll" have
the chain spheres as rows (chain spheres x gravel, chain spheres x chain spheres), "wl" the
water particles, with the logs whose capsule they can reach as partners
(:func:`jdem.neighbors.search.water_log_pairs`); their candidates hold only the chain
spheres' Verlet reference.

Row entries equal to the list's pad value are empty slots. A row that would need more slots
than allocated sets ``overflow`` (sticky until the lists are reallocated); the runner then
replays the chunk on wider lists.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jdem.jaxmd import partition
from jdem.neighbors.cells import cell_search_pairs
from jdem.neighbors.search import search_log_pairs, search_pairs
from jdem.neighbors.species import (
    LOG_LISTS,
    WALLS,
    pad_value,
    rows_and_partners,
    species_positions,
)
from jdem.neighbors.walls import wall_pairs, wall_search
from jdem.pytree import pytree_dataclass, static_field
from jdem.system import System


@pytree_dataclass
class ContactList:
    """A jax-md candidate list and the pair rows derived from it at its last rebuild.

    candidates: jax-md NeighborList; idx (n_rows, C) int32 partner indices (pad = empty);
    overflow: bool, a derivation needed more than C slots in some row or more than P pairs;
    pairs (3, P) int32: row index, partner index and slot (row * C + column of ``idx``) of
    each listed pair, in row order; padding entries hold (n_rows, pad value, n_rows * C);
    cell_capacity (static): partners per cell of the cell search (0 without cell lists).
    """

    candidates: partition.NeighborList
    idx: jax.Array
    overflow: jax.Array
    pairs: jax.Array
    cell_capacity: int = static_field(default=0)


def pair_mask(name, cand_idx, position, radius, system: System):
    """Candidate rows in pair-row indexing and the mask of the pairs to keep."""
    rows, partners = rows_and_partners(name, system)
    pad = pad_value(name, system)
    idx = cand_idx[system.n_gravel :] if name == "wg" else cand_idx
    xr, rr = position[rows], radius[rows]
    xp, rp = position[partners], radius[partners]
    valid = idx < pad
    j = jnp.where(valid, idx, 0)
    dx = xr[:, None] - xp[j]
    reach = rr[:, None] + rp[j] + system.skin
    keep = valid & (jnp.sum(dx * dx, -1) < reach * reach)
    if name != "wg":
        keep = keep & (j > jnp.arange(idx.shape[0])[:, None])
    return idx, keep


def derive_pairs(name, cand_idx, position, radius, width: int, system: System):
    """Pair rows (n_rows, width) of list ``name`` from its candidates, and an overflow flag."""
    idx, keep = pair_mask(name, cand_idx, position, radius, system)
    pad = pad_value(name, system)
    if width > idx.shape[1]:
        idx = jnp.pad(idx, ((0, 0), (0, width - idx.shape[1])), constant_values=pad)
        keep = jnp.pad(keep, ((0, 0), (0, width - keep.shape[1])))
    order = jnp.argsort(~keep, axis=1, stable=True)[:, :width]
    kept = jnp.take_along_axis(jnp.where(keep, idx, pad), order, axis=1)
    return kept.astype(jnp.int32), jnp.any(jnp.sum(keep, 1) > width)


def flat_pairs(idx, capacity: int, pad: int):
    """The pairs of rows ``idx`` (n_rows, C) as one list (3, capacity), and an overflow flag.

    Rows must be compacted: a row's listed entries (partner < pad) come first, as every
    search, the allocation and :func:`jdem.neighbors.allocation.widen` give them. Entries are
    (row, partner, slot = row * C + column) in row order; unused entries hold (n_rows, pad,
    n_rows * C), indices that a segment sum drops and a gather fills. Entry e lies in the last
    row that starts at or before e (a scatter of one mark per row and a running sum: cheaper on
    XLA:CPU than one scatter per slot, 259 against 464 us for 3,947 rows of 12).
    """
    n_rows, width = idx.shape
    count = jnp.sum(idx < pad, 1, dtype=jnp.int32)
    start = jnp.cumsum(count) - count
    marks = jnp.zeros((capacity,), jnp.int32).at[start].add(1, mode="drop")
    row = jnp.cumsum(marks) - 1  # start[0] = 0: every entry has a row
    entry = jnp.arange(capacity, dtype=jnp.int32)
    used = entry < jnp.sum(count)
    slot = jnp.where(used, row * width + entry - start[row], n_rows * width)
    partner = jnp.where(used, idx.reshape(-1)[jnp.minimum(slot, n_rows * width - 1)], pad)
    pairs = jnp.stack([jnp.where(used, row, n_rows), partner, slot]).astype(jnp.int32)
    return pairs, jnp.sum(count) > capacity


def flat_list(name: str, idx, capacity: int, system: System, gate=None):
    """The flat list (3, capacity) of list ``name``'s rows and an overflow flag
    (:func:`jdem.neighbors.walls.wall_pairs` for "gw", staged with ``gate``; :func:`flat_pairs`
    for the particle lists)."""
    if name == WALLS:
        return wall_pairs(idx, capacity, gate)
    return flat_pairs(idx, capacity, pad_value(name, system))


def _reference_lists(lists: dict) -> list:
    """Lists whose Verlet references hold every particle and chain sphere once: one of the
    logs' lists (both), else "wg" (all particles), else one gravel list ("gg", else "gw")
    and "ww"."""
    logs = [n for n in LOG_LISTS if n in lists]
    if logs:
        return logs[:1]
    if "wg" in lists:
        return ["wg"]
    return [n for n in ("gg", WALLS) if n in lists][:1] + [n for n in ("ww",) if n in lists]


def stale(lists: dict, position, system: System):
    """True when a particle or chain sphere moved more than skin/2 since the last rebuild
    (Verlet check; ``position``: the points of
    :func:`jdem.neighbors.species.with_log_spheres`).

    Every list is rebuilt at once, from the same positions (:func:`rebuild`), so one test
    per particle suffices (:func:`_reference_lists`).
    """
    flags = []
    for name in _reference_lists(lists):
        cl = lists[name]
        dx = species_positions(name, position, system) - cl.candidates.reference_position
        flags.append(jnp.max(jnp.sum(dx * dx, -1), initial=0.0) > (0.5 * system.skin) ** 2)
    return jnp.any(jnp.stack(flags)) if flags else jnp.asarray(False)


def rebuild(lists: dict, position, radius, system: System, gate=None) -> dict:
    """Rebuild every list now: the pair rows straight from a search, then the flat list.

    Without cell lists (``system.cell_list`` off, small scenes) every row is tested against
    every partner (:func:`jdem.neighbors.search.search_pairs`), with them a cell search
    (:func:`jdem.neighbors.cells.cell_search_pairs`,
    cells of jax-md's size and capacity). The jax-md list keeps only its role as the Verlet
    reference (``reference_position``) and holds the allocation's candidate rows and cell
    capacity; jax-md's own update (a cell list over all particles for every species pair,
    or an N x N scatter) costs several times more than the searches. "gw" comes from
    :func:`jdem.neighbors.walls.wall_search`. ``gate``: the staging gate
    (:func:`jdem.staging.stage`); an ensemble passes one reduced over its members, without which
    ``vmap`` drops the staging. The logs' lists are searched by brute force whatever
    ``system.cell_list``. ``position``, ``radius``: the points of
    :func:`jdem.neighbors.species.with_log_spheres`.
    """
    out = {}
    if gate is None:
        gate = position[0, 0] == position[0, 0]
    for name, cl in force_rebuild(lists).items():
        x = species_positions(name, position, system)
        width = cl.idx.shape[1]
        cand = dataclasses.replace(cl.candidates, reference_position=x)
        if name == WALLS:
            idx, over = wall_search(position, radius, system), False
        elif name in LOG_LISTS:
            idx, over = search_log_pairs(name, position, radius, width, system)
        elif system.cell_list:
            cap = cl.cell_capacity
            idx, over = cell_search_pairs(name, position, radius, width, cap, system, gate)
        else:
            idx, over = search_pairs(name, position, radius, width, system)
        pairs, too_many = flat_list(name, idx, cl.pairs.shape[1], system, gate)
        out[name] = ContactList(cand, idx, cl.overflow | over | too_many, pairs, cl.cell_capacity)
    return out


def update(lists: dict, position, radius, system: System) -> dict:
    """Verlet update: rebuild every list if a particle or chain sphere moved more than skin/2
    (``position``, ``radius``: as :func:`rebuild` takes them)."""
    return jax.lax.cond(
        stale(lists, position, system),
        lambda ls: rebuild(ls, position, radius, system),
        lambda ls: ls,
        lists,
    )


def force_rebuild(lists: dict) -> dict:
    """Mark every list stale so that the next :func:`update` rebuilds it."""
    return {
        name: dataclasses.replace(
            cl,
            candidates=dataclasses.replace(
                cl.candidates,
                reference_position=jnp.full_like(cl.candidates.reference_position, jnp.inf),
            ),
        )
        for name, cl in lists.items()
    }


def overflowed(lists: dict):
    """True where any list (its candidates, their cell list or its pair rows) ran out of room."""
    flags = [
        jnp.asarray(cl.candidates.did_buffer_overflow, bool) | cl.overflow for cl in lists.values()
    ]
    return jnp.any(jnp.stack(flags)) if flags else jnp.asarray(False)


def capacities(lists: dict) -> dict:
    """Row widths per list: (candidate slots, pair slots); batched lists give the same."""
    return {
        name: (int(cl.candidates.idx.shape[-1]), int(cl.idx.shape[-1]))
        for name, cl in lists.items()
    }


def sizes(lists: dict) -> dict:
    """Every allocation of each list: (candidate slots, pair slots, flat pairs, cell capacity)."""
    return {
        name: (*capacities({name: cl})[name], int(cl.pairs.shape[-1]), cl.cell_capacity)
        for name, cl in lists.items()
    }
