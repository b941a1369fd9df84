"""Allocation on the host: every list built from scratch, its widths set (from the fullest row
and a capacity multiplier), grown after an overflow, and a state moved onto wider lists."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jdem.jaxmd import partition, space
from jdem.neighbors.cells import initial_cell_capacity
from jdem.neighbors.history import slot_histories
from jdem.neighbors.lists import ContactList, derive_pairs, flat_list, pair_mask, sizes
from jdem.neighbors.search import search_log_pairs
from jdem.neighbors.species import (
    LOG_LISTS,
    WALLS,
    neighbour_box,
    pad_value,
    reference_only,
    species_positions,
)
from jdem.neighbors.walls import wall_candidates, wall_flat_capacity, wall_search
from jdem.system import GRAVEL_WALL, System


@functools.lru_cache(maxsize=64)
def neighbor_fns(system: System) -> dict:
    """jax-md NeighborListFns for each candidate list the scene needs (Dense, free space).

    Cached per System: the functions are static fields of every NeighborList, so the same
    objects must be reused for two loads of a scene to share one compiled rollout.
    """
    displacement, _ = space.free()
    n_gravel, n = system.n_gravel, system.n

    def water_rows_gravel_partners(idx):
        row = jnp.arange(idx.shape[0])[:, None]
        keep = (row >= n_gravel) & (idx < n_gravel)
        return jnp.where(keep, idx, n)

    fns = {}
    for name in (n for n in system.lists if n not in LOG_LISTS):
        fns[name] = partition.neighbor_list(
            displacement,
            neighbour_box(system),
            r_cutoff=system.cutoff(name),
            dr_threshold=system.skin,
            capacity_multiplier=system.capacity_multiplier,
            disable_cell_list=not system.cell_list,
            custom_mask_function=water_rows_gravel_partners if name == "wg" else None,
            format=partition.Dense,
        )
    return fns


@functools.partial(jax.jit, static_argnums=(0, 4))
def _fullest_row(name, cand_idx, position, radius, system: System):
    """The most pairs any row of list ``name`` keeps from its candidates."""
    _, keep = pair_mask(name, cand_idx, position, radius, system)
    return jnp.max(jnp.sum(keep, 1), initial=0)


# The host-side allocation as compiled programs: run op by op, its few dozen operations would
# each compile on their own (seconds per scene load on this CPU).
_derive_pairs = jax.jit(derive_pairs, static_argnums=(0, 4, 5))


_flat_list = jax.jit(flat_list, static_argnums=(0, 2, 3))


_wall_search = jax.jit(wall_search, static_argnums=2)


_search_log_pairs = jax.jit(search_log_pairs, static_argnums=(0, 3, 4))


def _pair_width(occupancy: int, system: System) -> int:
    """Pair-row width: capacity_multiplier x occupancy, at least min_capacity.

    Rows are cheap (forces run on the flat list; rows only hold the contact history and are
    rebuilt with the lists), so they start wide enough for the contacts a dam break brings
    (an overflow means a replay on a new, recompiled program)."""
    return max(math.ceil(system.capacity_multiplier * occupancy), system.min_capacity)


def _flat_capacity(count: int, n_rows: int, width: int, system: System) -> int:
    """Length of a flat pair list: capacity_multiplier x ``count`` pairs, at least
    min_capacity / 4 per row (a list that starts empty fills later), at most every slot."""
    floor = n_rows * max(1, system.min_capacity // 4)
    want = max(math.ceil(system.capacity_multiplier * count), floor)
    return max(1, min(want, n_rows * width))


def _log_list(name, position, radius, system: System, want_p: int, want_f: int) -> ContactList:
    """A logs' list (:data:`jdem.neighbors.species.LOG_LISTS`) from a brute-force search:
    pair rows of :func:`_pair_width` x the fullest row, the flat list of
    :func:`_flat_capacity`, candidates that hold only the chain spheres' reference (one
    padding column)."""
    pad = pad_value(name, system)
    every, _ = _search_log_pairs(name, position, radius, max(pad, 1), system)
    fullest = int(np.max(np.sum(np.asarray(every) < pad, 1), initial=0))
    width = max(_pair_width(fullest, system), want_p)
    idx, _ = _search_log_pairs(name, position, radius, width, system)
    count = int(np.sum(np.asarray(idx) < pad))
    flat = max(_flat_capacity(count, idx.shape[0], width, system), want_f)
    pairs, _ = _flat_list(name, idx, min(flat, idx.size), system)
    reference = species_positions(name, position, system)
    cand = reference_only(jnp.full((reference.shape[0], 1), pad, jnp.int32), reference)
    return ContactList(cand, idx, jnp.asarray(False), pairs)


def allocate(fns: dict, position, radius, system: System, min_widths: dict | None = None):
    """Build every list from scratch on the host (sets capacities; outside jit).

    Candidate rows get capacity_multiplier x the fullest row, at least ``system.min_capacity``
    slots; pair rows the same (:func:`_pair_width`): a list that starts empty (water above
    the gravel) must still hold the contacts that come later.
    The flat pair list gets capacity_multiplier x the pairs (see :func:`_flat_capacity`).
    ``min_widths`` {name: (candidate slots, pair slots[, flat pairs[, cell capacity]])} raises
    them (see :func:`grown`). "gw" rows are one slot per plane; its flat list gets
    capacity_multiplier x the entries, or x n_gravel if more (:func:`wall_flat_capacity`).
    The logs' lists come from a brute-force search (:func:`_log_list`). ``position``,
    ``radius``: the points of :func:`jdem.neighbors.species.with_log_spheres`.
    """
    out = {}
    for name in system.lists:
        want_c, want_p, want_f, want_l = (
            tuple((min_widths or {}).get(name, (system.min_capacity, 0))) + (0, 0)
        )[:4]
        if name in LOG_LISTS:
            out[name] = _log_list(name, position, radius, system, want_p, want_f)
            continue
        x = species_positions(name, position, system)
        nb = fns[name].allocate(x)
        if nb.idx.shape[1] < want_c:
            nb = fns[name].allocate(x, want_c - nb.idx.shape[1])
        if nb.cell_list_fn is not None:  # jax-md makes a new closure per allocation
            nb = dataclasses.replace(nb, cell_list_fn=_cell_list_fns(system, name))
        fullest = int(_fullest_row(name, nb.idx, position, radius, system))
        width = max(_pair_width(fullest, system), want_p)
        idx, _ = _derive_pairs(name, nb.idx, position, radius, width, system)
        pad = pad_value(name, system)
        count = int(np.sum(np.asarray(idx) < pad))
        flat = max(_flat_capacity(count, idx.shape[0], width, system), want_f)
        pairs, _ = _flat_list(name, idx, min(flat, idx.size), system)
        cap = max(initial_cell_capacity(name, position, system), want_l) if system.cell_list else 0
        out[name] = ContactList(nb, idx, jnp.asarray(False), pairs, cap)
    if system.has(GRAVEL_WALL):
        want_f = (tuple((min_widths or {}).get(WALLS, ())) + (0, 0, 0))[2]
        idx = _wall_search(position, radius, system)
        count = int(np.sum(np.asarray(idx) < len(system.planes)))
        flat = min(max(wall_flat_capacity(count, system), want_f), idx.size)
        pairs, _ = _flat_list(WALLS, idx, flat, system)
        out[WALLS] = ContactList(wall_candidates(position, system), idx, jnp.asarray(False), pairs)
    return out


def grown(lists: dict, factor: int = 2, extra: int = 0) -> dict:
    """Widths ``factor`` x the current ones + ``extra`` slots per row, for :func:`allocate`."""
    rows_of = {name: int(cl.idx.shape[-2]) for name, cl in lists.items()}
    return {
        name: (
            factor * c + extra,
            factor * p + extra,
            factor * f + extra * rows_of[name],
            factor * cap + extra,
        )
        for name, (c, p, f, cap) in sizes(lists).items()
    }


@functools.lru_cache(maxsize=64)
def _cell_list_fns(system: System, name: str):
    """The cell-list functions of list ``name``, one object per System (see neighbor_fns)."""
    return partition.cell_list(
        neighbour_box(system), system.cutoff(name) + system.skin, system.capacity_multiplier
    )


def _pad_columns(a, width, value):
    extra = [(0, 0)] * a.ndim
    extra[1] = (0, width - a.shape[1])
    return jnp.pad(a, extra, constant_values=value)


def widen(lists_old: dict, lists_wide: dict, history: dict, system: System):
    """Move a chunk-start state onto wider lists without changing its contacts.

    ``lists_wide`` are freshly allocated lists with more capacity. Their candidate and pair
    rows and reference positions are replaced by the old ones (rows padded to the new widths),
    and the per-slot histories ("gg", the logs' "lg", "ll") are padded the same way: the
    state's contacts and its next rebuild are those of the old state, only with room to spare.
    """
    out, hist = {}, dict(history)
    for name, wide in lists_wide.items():
        old = lists_old[name]
        c_width = max(wide.candidates.idx.shape[1], old.candidates.idx.shape[1])
        p_width = max(wide.idx.shape[1], old.idx.shape[1])
        cand_pad = system.n if name == "wg" else pad_value(name, system)
        cand = dataclasses.replace(
            wide.candidates,
            idx=_pad_columns(old.candidates.idx, c_width, cand_pad),
            reference_position=old.candidates.reference_position,
            max_occupancy=c_width,
        )
        pad = pad_value(name, system)
        idx = _pad_columns(old.idx, p_width, pad)
        flat = min(max(wide.pairs.shape[1], old.pairs.shape[1]), idx.shape[0] * p_width)
        pairs, _ = _flat_list(name, idx, flat, system)
        cap = max(wide.cell_capacity, old.cell_capacity)
        out[name] = ContactList(cand, idx, jnp.asarray(False), pairs, cap)
    for key, name in slot_histories(hist, out).items():
        hist[key] = _pad_columns(hist[key], out[name].idx.shape[1], 0.0)
    return out, hist
