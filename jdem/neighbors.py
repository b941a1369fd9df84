"""jax-md neighbour lists per species pair, forced rebuilds and contact-history remap.

One dense list per species pair keeps rows narrow (DESIGN.md; issue 4): "gg"
(gravel rows, gravel partners), "ww" (water rows, water partners) and "wg"
(water rows, gravel partners; built on all particles with a species mask).
Row entries equal to the list's pad value are empty slots.
"""

from __future__ import annotations

import dataclasses
import functools

import jax.numpy as jnp
import numpy as np
from jax_md import partition, space

from jdem.system import System


def _pad(system: System) -> float:
    """Space around the domain box in the neighbour box: one cutoff [m].

    A particle outside the domain box stops the run (health check) within the step, so one
    cutoff keeps every listed particle inside the cell grid; a larger pad only adds empty cells.
    """
    return max((c for _, c in system.cutoffs), default=0.0)


def _box(system: System):
    size = np.subtract(system.domain_hi, system.domain_lo) + 2.0 * _pad(system)
    return jnp.asarray(size, jnp.dtype(system.precision))


def _shift(position, system: System):
    return position + jnp.asarray(_pad(system) - np.asarray(system.domain_lo), position.dtype)


def species_positions(name: str, position, system: System):
    """Positions a list is built on: gravel, water or all particles (shifted into the box)."""
    x = _shift(position, system)
    if name == "gg":
        return x[: system.n_gravel]
    if name == "ww":
        return x[system.n_gravel :]
    return x


def pad_value(name: str, system: System) -> int:
    """Index that marks an empty slot in the rows of list ``name``."""
    return {"gg": system.n_gravel, "ww": system.n_water, "wg": system.n}[name]


def rows(nbrs, name: str, system: System):
    """Rows of list ``name``: (n_rows, capacity) partner indices into that species' arrays."""
    idx = nbrs[name].idx
    return idx[system.n_gravel :] if name == "wg" else idx


@functools.lru_cache(maxsize=64)
def neighbor_fns(system: System) -> dict:
    """jax-md NeighborListFns for each list the scene needs (Dense format, free space).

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
    for name in system.lists:
        fns[name] = partition.neighbor_list(
            displacement,
            _box(system),
            r_cutoff=system.cutoff(name),
            dr_threshold=system.skin,
            capacity_multiplier=system.capacity_multiplier,
            disable_cell_list=not system.cell_list,
            custom_mask_function=water_rows_gravel_partners if name == "wg" else None,
            format=partition.Dense,
        )
    return fns


def allocate(fns: dict, position, system: System, extra_capacity: int = 0) -> dict:
    """Build every list from scratch on the host (sets capacities; outside jit).

    Capacity is capacity_multiplier x the current fullest row + ``extra_capacity``, at
    least ``system.min_capacity`` (or the row limit of a small list): a list that starts
    empty (water above the gravel) must still hold the contacts that come later.
    """
    out = {}
    for name in system.lists:
        x = species_positions(name, position, system)
        nb = fns[name].allocate(x, extra_capacity)
        if nb.idx.shape[1] < system.min_capacity:
            nb = fns[name].allocate(x, extra_capacity + system.min_capacity - nb.idx.shape[1])
        if nb.cell_list_fn is not None:  # jax-md makes a new closure per allocation
            nb = dataclasses.replace(nb, cell_list_fn=_cell_list_fns(system, name))
        out[name] = nb
    return out


@functools.lru_cache(maxsize=64)
def _cell_list_fns(system: System, name: str):
    """The cell-list functions of list ``name``, one object per System (see neighbor_fns)."""
    return partition.cell_list(_box(system), system.cutoff(name), system.capacity_multiplier)


def update(nbrs: dict, position, system: System) -> dict:
    """Verlet update of every list: rebuild where a particle moved more than skin/2."""
    return {name: nb.update(species_positions(name, position, system)) for name, nb in nbrs.items()}


def force_rebuild(nbrs: dict) -> dict:
    """Mark every list stale so that the next :func:`update` rebuilds it."""
    return {
        name: dataclasses.replace(
            nb, reference_position=jnp.full_like(nb.reference_position, jnp.inf)
        )
        for name, nb in nbrs.items()
    }


def overflowed(nbrs: dict):
    """True where any list (or its cell list) ran out of capacity."""
    flags = [jnp.asarray(nb.did_buffer_overflow, bool) for nb in nbrs.values()]
    return jnp.any(jnp.stack(flags)) if flags else jnp.asarray(False)


def capacities(nbrs: dict) -> dict:
    return {name: int(nb.idx.shape[1]) for name, nb in nbrs.items()}


def remap_history(history, idx_old, idx_new, pad: int):
    """Carry per-slot contact history to the new list by partner id.

    Args:
      history: (n, C_old, 3) tangential displacements [m], one per old slot.
      idx_old: (n, C_old) partners of the old list; idx_new: (n, C_new).
    Returns:
      (n, C_new, 3): each new slot holds the history of the same partner in the old
      list, zero for a partner that is new. Contacts that ended already hold zeros.
    """
    match = (idx_new[:, :, None] == idx_old[:, None, :]) & (idx_new[:, :, None] < pad)
    return jnp.einsum("nab,nbk->nak", match.astype(history.dtype), history)


def widen(nbrs_old: dict, nbrs_wide: dict, history: dict, system: System):
    """Move a chunk-start state onto wider lists without changing its contacts.

    ``nbrs_wide`` are freshly allocated lists with more capacity. Their rows are
    replaced by the old rows padded to the new width, and the "gg" history is padded
    the same way, so the first (forced) rebuild remaps history exactly as a run with
    ample capacity would.
    """
    out, hist = {}, dict(history)
    for name, wide in nbrs_wide.items():
        old = nbrs_old[name].idx
        width = max(wide.idx.shape[1], old.shape[1])
        idx = jnp.pad(
            old, ((0, 0), (0, width - old.shape[1])), constant_values=pad_value(name, system)
        )
        out[name] = dataclasses.replace(wide, idx=idx, max_occupancy=width)
        if name == "gg":
            for key in [k for k in hist if k.startswith("gg")]:
                h = hist[key]
                hist[key] = jnp.pad(h, ((0, 0), (0, width - h.shape[1]), (0, 0)))
    return out, hist
