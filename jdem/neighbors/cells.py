"""Cell search for large scenes: partners sorted by cell, each row tests the 27 cells around
its own ("ww": the half stencil), cells at least one reach wide."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jdem.neighbors.search import pack_rows, select_columns
from jdem.neighbors.species import box_margin, rows_and_partners, to_box
from jdem.staging import stage
from jdem.system import System

NEIGHBOUR_CELLS = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
"""The 27 cell offsets of a cell's neighbourhood (itself included), in lexicographic order."""


HALF_CELLS = NEIGHBOUR_CELLS[13:]
"""Offset 0 and the 13 offsets after it: of every other offset o, exactly one of o and -o
(the half stencil; entry k of NEIGHBOUR_CELLS is minus entry 26 - k)."""


def _grid(name: str, system: System):
    """Cells per axis (3,) and cell edge (3,) [m] of list ``name``'s search grid: cells at
    least one reach (the pair's largest contact range + skin) wide over the neighbour box."""
    box = np.subtract(system.domain_hi, system.domain_lo) + 2.0 * box_margin(system)
    reach = system.cutoff(name) + system.skin
    cells = np.maximum(np.floor(box / reach), 1).astype(int)
    return tuple(int(c) for c in cells), box / cells


def cell_order(cell, n_cells: int):
    """Indices sorting ``cell`` (n,) int32 in [0, n_cells) stably, and the sorted cells.

    One int32 key, cell x n + index, sorts about 6 x faster on XLA:CPU than ``argsort``'s
    sort of two operands (3,947 water cells: 155 against 1,010 us);
    where the key would not fit in int32 it falls back to ``argsort``.
    """
    n = cell.shape[0]
    if n_cells * n < 2**31:
        key = jnp.sort(cell * n + jnp.arange(n, dtype=jnp.int32))
        return key % n, key // n
    order = jnp.argsort(cell).astype(jnp.int32)
    return order, cell[order]


def count_bits(cell_capacity: int) -> int:
    """Bits of a cell table word that hold a cell's count (up to ``cell_capacity``)."""
    return int(cell_capacity).bit_length()


def cell_table(cell, cell_capacity: int, n_cells: int):
    """Partners sorted by cell and one int32 per cell: ``start << b | min(count, cap)``.

    ``cell`` (n,) int32 in [0, n_cells); cap = ``cell_capacity``, b = :func:`count_bits`.
    Returns the sorting order (n,), the table (n_cells,) (0 for an empty cell) and the
    fullest cell's count. The table is written by one scatter at each cell's last partner
    and read by one gather per stencil cell (a (start, count) pair table needed two
    scatters, two fills and twice the memory).
    """
    n, bits = cell.shape[0], count_bits(cell_capacity)
    if n >= 2 ** (31 - bits):
        raise ValueError(f"cell search: {n} partners, cell capacity {cell_capacity}: over int32")
    order, lin = cell_order(cell, n_cells)
    at = jnp.arange(n, dtype=jnp.int32)
    change, edge = lin[1:] != lin[:-1], jnp.ones((1,), bool)
    head, last = jnp.concatenate([edge, change]), jnp.concatenate([change, edge])
    start = jax.lax.cummax(jnp.where(head, at, 0))
    count = at - start + 1
    word = (start << bits) | jnp.minimum(count, cell_capacity)
    table = (
        jnp.zeros((n_cells,), jnp.int32).at[jnp.where(last, lin, n_cells)].set(word, mode="drop")
    )
    return order, table, jnp.max(count, initial=0)


def cell_search_pairs(
    name, position, radius, width: int, cell_capacity: int, system: System, gate=None
):
    """Pair rows (n_rows, width) of list ``name`` from a cell search (large scenes).

    The partners are sorted by cell (:func:`cell_table`); each row tests the partners of the
    27 cells around its own, up to ``cell_capacity`` per cell, with the criterion of
    :func:`jdem.neighbors.search.search_pairs`, reading their positions and radii from copies
    in cell order (a cell's partners are contiguous there). Rows list partners in cell order.
    "ww" searches the half stencil (:data:`HALF_CELLS`): a pair lies in the row of the particle
    whose cell has the other's at a stencil offset (partner j > i within one cell), each pair
    once, in half the cell tests (a water-water rebuild at N = 5,000: 6.4 against 4.7 ms). "gg"
    keeps the full stencil and j > i: its contact history is matched by (row, partner) at each
    rebuild, and a pair that changed rows would lose it. Returns the rows and an overflow flag
    (a row with more than ``width`` pairs, or a cell with more than ``cell_capacity`` partners).
    ``gate``: the staging gate (made from ``position`` if None; see
    :func:`jdem.neighbors.lists.rebuild`).
    """
    rows, partners = rows_and_partners(name, system)
    cells, edge = _grid(name, system)
    x = to_box(position, system)
    xr, rr = x[rows], radius[rows]
    xp, rp = x[partners], radius[partners]
    n_p = xp.shape[0]
    shape = jnp.asarray(cells, jnp.int32)

    def cell_of(pos):
        c = jnp.floor(pos / jnp.asarray(edge, pos.dtype)).astype(jnp.int32)
        return jnp.clip(c, 0, shape - 1)

    def linear(c):
        return c[..., 0] + cells[0] * (c[..., 1] + cells[1] * c[..., 2])

    n_cells = int(np.prod(cells))
    if gate is None:
        gate = position[0, 0] == position[0, 0]
    partner_cell = linear(cell_of(xp))
    order, table, fullest = cell_table(partner_cell, cell_capacity, n_cells)
    xs, rs = xp[order], rp[order]
    n_r = xr.shape[0]
    # where rows are partners ("gg", "ww"), rows in cell order too: neighbouring rows then read
    # neighbouring partners (sorting the "wg" rows cost more than it saved)
    row_order = jnp.arange(n_r, dtype=jnp.int32) if name == "wg" else order
    xr, rr = xr[row_order], rr[row_order]
    half = name == "ww"
    stencil = HALF_CELLS if half else NEIGHBOUR_CELLS
    (own,) = stage(gate, cell_of(xr))  # else recomputed per stencil cell
    around = own[:, None, :] + jnp.asarray(stencil, jnp.int32)[None]
    inside = jnp.all((around >= 0) & (around < shape), -1)
    word = jnp.where(inside, table[linear(jnp.clip(around, 0, shape - 1))], 0)
    bits = count_bits(cell_capacity)
    # staged: fused into the test and the final gather, the lookup ran once per slot
    first, held = stage(gate, word >> bits, word & ((1 << bits) - 1))  # (n_rows, cells)
    k = jnp.arange(cell_capacity, dtype=jnp.int32)
    listed = (k[None, None, :] < held[..., None]).reshape(n_r, -1)
    slot = jnp.minimum(first[..., None] + k, n_p - 1).reshape(n_r, -1)
    d2 = sum((xr[:, None, c] - xs[slot, c]) ** 2 for c in range(3))
    reach = rr[:, None] + rs[slot] + system.skin
    keep = listed & (d2 < reach * reach)
    if name != "wg":
        above = order[slot] > row_order[:, None]
        own_cell = jnp.arange(slot.shape[1]) < cell_capacity  # stencil entry 0: offset 0
        keep = keep & (above | ~own_cell[None] if half else above)
    (words,) = stage(gate, pack_rows(keep))
    column, found = select_columns(words, width, keep.shape[1])
    chosen = jnp.take_along_axis(slot, jnp.minimum(column, slot.shape[1] - 1), 1)
    idx = jnp.where(column < keep.shape[1], order[chosen], n_p)
    if name != "wg":  # back to particle order
        rank = jnp.zeros((n_r,), jnp.int32).at[order].set(jnp.arange(n_r, dtype=jnp.int32))
        idx = idx[rank]
    over = jnp.any(found > width) | (fullest > cell_capacity)
    return idx.astype(jnp.int32), over


def initial_cell_capacity(name: str, position, system: System) -> int:
    """Partners per cell of the cell search: capacity_multiplier x the fullest cell, >= 2."""
    _, partners = rows_and_partners(name, system)
    cells, edge = _grid(name, system)
    x = np.asarray(to_box(position, system))[partners]
    c = np.clip(np.floor(x / edge).astype(int), 0, np.asarray(cells) - 1)
    lin = c[:, 0] + cells[0] * (c[:, 1] + cells[1] * c[:, 2])
    fullest = int(np.bincount(lin).max(initial=0)) if len(lin) else 0
    return max(2, math.ceil(system.capacity_multiplier * fullest))
