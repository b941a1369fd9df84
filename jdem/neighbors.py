"""Contact lists: jax-md Verlet candidates, and the half, size-aware pair rows derived from them.

One list per species pair keeps rows narrow (DESIGN.md; issue 4): "gg" (gravel rows,
gravel partners), "ww" (water rows, water partners) and "wg" (water rows, gravel
partners); and "gw" (gravel rows, the scene's planes as partners, :func:`wall_search`), so
that the gravel-wall law runs on the (particle, plane) entries that can touch, not on every
particle x every plane. Each is a :class:`ContactList`:

- ``candidates``: a jax-md Dense neighbour list with cutoff = the pair's largest contact
  range (``system.cutoff``) + ``system.skin``: allocated on the host, then only the Verlet
  reference (rebuild when a particle moved more than skin/2); the rows are rebuilt by jdem's
  own searches, brute force on small scenes and a cell search on large ones
  (:func:`rebuild`); "gw" has every plane as a candidate of every gravel particle
  (:func:`wall_candidates`) and the same Verlet reference;
- ``idx``: at each rebuild of the candidates, the pairs that can come into contact before
  the next rebuild are kept, d < r_i + r_j + skin (LAMMPS's size-aware lists), each pair
  once (partner j > i in "gg" and "ww", except that the cell search puts a "ww" pair in
  either row, by its cells, :func:`cell_search_pairs`; "wg" holds each water-gravel pair
  once anyway), compacted into rows of a fixed width (the contact history lives in these
  slots); "gw" rows have one column per plane, holding the plane where gap < r + skin
  (:func:`wall_search`);
- ``pairs``: the same pairs as one flat list (row, partner, slot), in row order, padded to a
  fixed length. Forces are evaluated on this list, so the work per step follows the number of
  pairs, not rows x the fullest row; each pair's force goes to its row particle and, negated,
  to its partner by segment sums, so each pair is computed once and is exactly antisymmetric.

Row entries equal to the list's pad value are empty slots. A row that would need more slots
than allocated sets ``overflow`` (sticky until the lists are reallocated); the runner then
replays the chunk on wider lists.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jdem.geometry import plane_distance
from jdem.jaxmd import partition, space
from jdem.pytree import pytree_dataclass, static_field
from jdem.staging import stage
from jdem.system import GRAVEL_WALL, System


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


def _pad(system: System) -> float:
    """Space around the domain box in the neighbour box: one candidate cutoff [m].

    A particle outside the domain box stops the run (health check) within the step, so one
    cutoff keeps every listed particle inside the cell grid; a larger pad only adds empty cells.
    """
    return max((c for _, c in system.cutoffs), default=0.0) + system.skin


def _box(system: System):
    size = np.subtract(system.domain_hi, system.domain_lo) + 2.0 * _pad(system)
    return jnp.asarray(size, jnp.dtype(system.precision))


def _shift(position, system: System):
    return position + jnp.asarray(_pad(system) - np.asarray(system.domain_lo), position.dtype)


WALLS = "gw"
"""The gravel-plane list: gravel rows, plane partners (the GRAVEL_WALL term's key)."""


def species_positions(name: str, position, system: System):
    """Positions a candidate list is built on: gravel, water or all (shifted into the box)."""
    x = _shift(position, system)
    if name in ("gg", WALLS):
        return x[: system.n_gravel]
    if name == "ww":
        return x[system.n_gravel :]
    return x


def pad_value(name: str, system: System) -> int:
    """Index that marks an empty slot in the pair rows of list ``name``."""
    pads = {"gg": system.n_gravel, "ww": system.n_water, "wg": system.n_gravel}
    return len(system.planes) if name == WALLS else pads[name]


def _rows_and_partners(name: str, system: System):
    """(row slice, partner slice) of the particle arrays for list ``name``."""
    ng, n = system.n_gravel, system.n
    return {
        "gg": (slice(0, ng), slice(0, ng)),
        "ww": (slice(ng, n), slice(ng, n)),
        "wg": (slice(ng, n), slice(0, ng)),
    }[name]


def _pair_mask(name, cand_idx, position, radius, system: System):
    """Candidate rows in pair-row indexing and the mask of the pairs to keep."""
    rows, partners = _rows_and_partners(name, system)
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
    idx, keep = _pair_mask(name, cand_idx, position, radius, system)
    pad = pad_value(name, system)
    if width > idx.shape[1]:
        idx = jnp.pad(idx, ((0, 0), (0, width - idx.shape[1])), constant_values=pad)
        keep = jnp.pad(keep, ((0, 0), (0, width - keep.shape[1])))
    order = jnp.argsort(~keep, axis=1, stable=True)[:, :width]
    kept = jnp.take_along_axis(jnp.where(keep, idx, pad), order, axis=1)
    return kept.astype(jnp.int32), jnp.any(jnp.sum(keep, 1) > width)


WORD = 32
"""Bits per word of the packed row masks of :func:`select_columns`."""


def _exclusive_prefix(counts):
    """Exclusive prefix sums along the last axis, and the totals; unrolled (short axes:
    cheaper on XLA:CPU than ``jnp.cumsum``, which lowers to a scan of several kernels)."""
    total = jnp.zeros(counts.shape[:-1], counts.dtype)
    out = []
    for k in range(counts.shape[-1]):
        out.append(total)
        total = total + counts[..., k]
    return jnp.stack(out, -1), total


def _select_in_word(word, rank):
    """Bit position of the ``rank``-th (0-based) set bit of uint32 ``word`` (binary search)."""
    pos = jnp.zeros(word.shape, jnp.int32)
    for half in (16, 8, 4, 2, 1):
        low = jax.lax.population_count(word & jnp.uint32((1 << half) - 1)).astype(jnp.int32)
        up = rank >= low
        rank = jnp.where(up, rank - low, rank)
        word = jnp.where(up, word >> half, word)
        pos = pos + jnp.where(up, half, 0)
    return pos


def select_columns(words, width: int, m: int):
    """The first ``width`` set columns of each row of a packed mask, in column order.

    ``words`` (n, ceil(m / 32)) uint32 holds row i's columns 32 w .. 32 w + 31 in word w
    (bit b = column 32 w + b). Returns columns (n, width) int32 (m where a row has fewer)
    and the count per row. Each output slot finds its bit by population counts: no sort,
    scan or scatter (each of which costs XLA:CPU far more here).
    """
    counts = jax.lax.population_count(words).astype(jnp.int32)
    before, count = _exclusive_prefix(counts)
    rank = jnp.arange(width, dtype=jnp.int32)[None, :]
    # the word holding each slot's bit: the number of words that end at or before the rank
    w = jnp.sum((before + counts)[:, None, :] <= rank[..., None], -1).astype(jnp.int32)
    w = jnp.minimum(w, words.shape[1] - 1)
    word = jnp.take_along_axis(words, w, 1)
    bit = _select_in_word(word, rank - jnp.take_along_axis(before, w, 1))
    column = jnp.where(rank < count[:, None], w * WORD + bit, m)
    return column.astype(jnp.int32), count


def pack_rows(mask):
    """Row mask (n, m) bool -> words (n, ceil(m / 32)) uint32 for :func:`select_columns`."""
    n, m = mask.shape
    per_row = -(-m // WORD)
    bits = jnp.pad(mask, ((0, 0), (0, per_row * WORD - m))).reshape(n, per_row, WORD)
    shifts = jnp.arange(WORD, dtype=jnp.uint32)
    return jnp.sum(bits.astype(jnp.uint32) << shifts, -1, dtype=jnp.uint32)


def _near_words(xr, rr, xp, rp, skin, half: bool, gate):
    """Packed mask (n_rows, ceil(m / 32)) of the pairs with d < r_i + r_j + skin (and partner
    index above the row's with ``half``). The test runs as one elementwise kernel on a
    (rows, words, 32) layout, staged, then packs (a reduction that would otherwise run the
    test itself element by element)."""
    n, m = xr.shape[0], xp.shape[0]
    per_row = -(-m // WORD)
    extra = per_row * WORD - m
    far = jnp.asarray(np.finfo(np.float32).max / 4, xp.dtype)
    xp = jnp.pad(xp, ((0, extra), (0, 0)), constant_values=far).reshape(per_row, WORD, 3)
    rp = jnp.pad(rp, (0, extra)).reshape(per_row, WORD)
    d2 = sum((xr[:, None, None, k] - xp[None, :, :, k]) ** 2 for k in range(3))
    reach = rr[:, None, None] + rp[None] + skin
    near = d2 < reach * reach
    if half:
        partner = jnp.arange(per_row * WORD).reshape(per_row, WORD)
        near = near & (partner[None] > jnp.arange(n)[:, None, None])
    shifts = jnp.arange(WORD, dtype=jnp.uint32)
    (bits,) = stage(gate, near.astype(jnp.uint32) << shifts)
    return jnp.sum(bits, -1, dtype=jnp.uint32)


def search_pairs(name, position, radius, width: int, system: System):
    """Pair rows (n_rows, width) of list ``name`` by testing every row against every partner.

    Each kept pair has d < r_i + r_j + skin, partner index above the row's for "gg" and "ww";
    rows list partners in index order (as :func:`derive_pairs` does from jax-md's brute-force
    candidates). Returns the rows and an overflow flag (a row with more than ``width``).
    """
    rows, partners = _rows_and_partners(name, system)
    xp, rp = position[partners], radius[partners]
    gate = position[0, 0] == position[0, 0]
    words = _near_words(position[rows], radius[rows], xp, rp, system.skin, name != "wg", gate)
    (words,) = stage(gate, words)  # else fused into each of its consumers
    column, count = select_columns(words, width, xp.shape[0])
    return column, jnp.any(count > width)


NEIGHBOUR_CELLS = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
"""The 27 cell offsets of a cell's neighbourhood (itself included), in lexicographic order."""

HALF_CELLS = NEIGHBOUR_CELLS[13:]
"""Offset 0 and the 13 offsets after it: of every other offset o, exactly one of o and -o
(the half stencil; entry k of NEIGHBOUR_CELLS is minus entry 26 - k)."""


def _grid(name: str, system: System):
    """Cells per axis (3,) and cell edge (3,) [m] of list ``name``'s search grid: cells at
    least one reach (the pair's largest contact range + skin) wide over the neighbour box."""
    box = np.subtract(system.domain_hi, system.domain_lo) + 2.0 * _pad(system)
    reach = system.cutoff(name) + system.skin
    cells = np.maximum(np.floor(box / reach), 1).astype(int)
    return tuple(int(c) for c in cells), box / cells


def cell_order(cell, n_cells: int):
    """Indices sorting ``cell`` (n,) int32 in [0, n_cells) stably, and the sorted cells.

    One int32 key, cell x n + index, sorts about 6 x faster on XLA:CPU than ``argsort``'s
    sort of two operands (3,947 water cells: 155 against 1,010 us, docs/PERFORMANCE.md T13);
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
    scatters, two fills and twice the memory: docs/PERFORMANCE.md T16).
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
    :func:`search_pairs`, reading their positions and radii from copies in cell order (a
    cell's partners are contiguous there). Rows list partners in cell order. "ww" searches
    the half stencil (:data:`HALF_CELLS`): a pair lies in the row of the particle whose cell
    has the other's at a stencil offset (partner j > i within one cell), each pair once, in
    half the cell tests (a water-water rebuild at N = 5,000: 6.4 against 4.7 ms,
    docs/PERFORMANCE.md T13). "gg" keeps the full stencil and j > i: its contact history is
    matched by (row, partner) at each rebuild, and a pair that changed rows would lose it.
    Returns the rows and an overflow flag (a row with more than ``width`` pairs, or a cell
    with more than ``cell_capacity`` partners). ``gate``: the staging gate (made from
    ``position`` if None; see :func:`rebuild`).
    """
    rows, partners = _rows_and_partners(name, system)
    cells, edge = _grid(name, system)
    x = _shift(position, system)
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
    # neighbouring partners (sorting the "wg" rows cost more than it saved, T16)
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
    unrolled sum over the few planes), then one scatter. Against :func:`flat_pairs` on rows
    compacted first it compiles in 0.8-0.9 against 1.3-1.5 s (docs/PERFORMANCE.md T14).
    """
    n_rows, k = idx.shape
    listed = idx < k
    within, count = _exclusive_prefix(listed.astype(jnp.int32))
    (start,) = stage(gate, jnp.cumsum(count) - count)
    target = jnp.where(listed, start[:, None] + within, capacity).reshape(-1)
    every = jnp.arange(n_rows * k, dtype=jnp.int32)
    slot = jnp.full((capacity,), n_rows * k, jnp.int32).at[target].set(every, mode="drop")
    (slot,) = stage(gate, slot)
    used = slot < n_rows * k
    pairs = jnp.stack([jnp.where(used, slot // k, n_rows), jnp.where(used, slot % k, k), slot])
    return pairs, jnp.sum(count) > capacity


def flat_list(name: str, idx, capacity: int, system: System, gate=None):
    """The flat list (3, capacity) of list ``name``'s rows and an overflow flag
    (:func:`wall_pairs` for "gw", staged with ``gate``; :func:`flat_pairs` for the particle
    lists)."""
    if name == WALLS:
        return wall_pairs(idx, capacity, gate)
    return flat_pairs(idx, capacity, pad_value(name, system))


def wall_candidates(position, system: System):
    """The "gw" candidate list: every plane for every gravel particle, referenced at
    ``position`` (a jax-md Dense NeighborList built directly: it is never updated, only
    read for its Verlet reference)."""
    k = len(system.planes)
    idx = jnp.broadcast_to(jnp.arange(k, dtype=jnp.int32), (system.n_gravel, k))
    return partition.NeighborList(
        idx=idx,
        reference_position=species_positions(WALLS, position, system),
        error=partition.PartitionError(jnp.zeros((), jnp.uint8)),
        cell_list_capacity=None,
        max_occupancy=k,
        format=partition.Dense,
        cell_size=None,
        cell_list_fn=None,
        update_fn=None,
    )


def flat_pairs(idx, capacity: int, pad: int):
    """The pairs of rows ``idx`` (n_rows, C) as one list (3, capacity), and an overflow flag.

    Rows must be compacted: a row's listed entries (partner < pad) come first, as every
    search, the allocation and :func:`widen` give them. Entries are (row, partner, slot = row
    * C + column) in row order; unused entries hold (n_rows, pad, n_rows * C), indices that a
    segment sum drops and a gather fills. Entry e lies in the last row that starts at or
    before e (a scatter of one mark per row and a running sum: cheaper on XLA:CPU than one
    scatter per slot, 259 against 464 us for 3,947 rows of 12, docs/PERFORMANCE.md T13).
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


def _flat_capacity(count: int, n_rows: int, width: int, system: System) -> int:
    """Length of a flat pair list: capacity_multiplier x ``count`` pairs, at least
    min_capacity / 4 per row (a list that starts empty fills later), at most every slot."""
    floor = n_rows * max(1, system.min_capacity // 4)
    want = max(math.ceil(system.capacity_multiplier * count), floor)
    return max(1, min(want, n_rows * width))


def _wall_capacity(count: int, system: System) -> int:
    """Length of the "gw" flat list: capacity_multiplier x ``count`` entries, at least
    capacity_multiplier x n_gravel (a scene that starts off the walls lands on the bed: the
    seed goes from 14 entries to 113 of its 120 particles), at most every entry."""
    ng, k = system.n_gravel, len(system.planes)
    want = math.ceil(system.capacity_multiplier * max(count, ng))
    return max(1, min(want, ng * k))


def rows(lists, name: str):
    """Pair rows of list ``name``: (n_rows, capacity) partner indices into that species."""
    return lists[name].idx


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


@functools.partial(jax.jit, static_argnums=(0, 4))
def _fullest_row(name, cand_idx, position, radius, system: System):
    """The most pairs any row of list ``name`` keeps from its candidates."""
    _, keep = _pair_mask(name, cand_idx, position, radius, system)
    return jnp.max(jnp.sum(keep, 1), initial=0)


# The host-side allocation as compiled programs: run op by op, its few dozen operations would
# each compile on their own (seconds per scene load on this CPU).
_derive_pairs = jax.jit(derive_pairs, static_argnums=(0, 4, 5))
_flat_list = jax.jit(flat_list, static_argnums=(0, 2, 3))
_wall_search = jax.jit(wall_search, static_argnums=2)


def _pair_width(occupancy: int, system: System) -> int:
    """Pair-row width: capacity_multiplier x occupancy, at least min_capacity.

    Rows are cheap (forces run on the flat list; rows only hold the contact history and are
    rebuilt with the lists), so they start wide enough for the contacts a dam break brings
    (an overflow means a replay on a new, recompiled program)."""
    return max(math.ceil(system.capacity_multiplier * occupancy), system.min_capacity)


def allocate(fns: dict, position, radius, system: System, min_widths: dict | None = None):
    """Build every list from scratch on the host (sets capacities; outside jit).

    Candidate rows get capacity_multiplier x the fullest row, at least ``system.min_capacity``
    slots; pair rows the same (:func:`_pair_width`): a list that starts empty (water above
    the gravel) must still hold the contacts that come later.
    The flat pair list gets capacity_multiplier x the pairs (see :func:`_flat_capacity`).
    ``min_widths`` {name: (candidate slots, pair slots[, flat pairs[, cell capacity]])} raises
    them (see :func:`grown`). "gw" rows are one slot per plane; its flat list gets
    capacity_multiplier x the entries, or x n_gravel if more (:func:`_wall_capacity`).
    """
    out = {}
    for name in system.lists:
        want_c, want_p, want_f, want_l = (
            tuple((min_widths or {}).get(name, (system.min_capacity, 0))) + (0, 0)
        )[:4]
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
        cap = max(_cell_capacity(name, position, system), want_l) if system.cell_list else 0
        out[name] = ContactList(nb, idx, jnp.asarray(False), pairs, cap)
    if system.has(GRAVEL_WALL):
        want_f = (tuple((min_widths or {}).get(WALLS, ())) + (0, 0, 0))[2]
        idx = _wall_search(position, radius, system)
        count = int(np.sum(np.asarray(idx) < len(system.planes)))
        flat = min(max(_wall_capacity(count, system), want_f), idx.size)
        pairs, _ = _flat_list(WALLS, idx, flat, system)
        out[WALLS] = ContactList(wall_candidates(position, system), idx, jnp.asarray(False), pairs)
    return out


def _cell_capacity(name: str, position, system: System) -> int:
    """Partners per cell of the cell search: capacity_multiplier x the fullest cell, >= 2."""
    _, partners = _rows_and_partners(name, system)
    cells, edge = _grid(name, system)
    x = np.asarray(_shift(position, system))[partners]
    c = np.clip(np.floor(x / edge).astype(int), 0, np.asarray(cells) - 1)
    lin = c[:, 0] + cells[0] * (c[:, 1] + cells[1] * c[:, 2])
    fullest = int(np.bincount(lin).max(initial=0)) if len(lin) else 0
    return max(2, math.ceil(system.capacity_multiplier * fullest))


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
        _box(system), system.cutoff(name) + system.skin, system.capacity_multiplier
    )


def _reference_lists(lists: dict) -> list:
    """Lists whose Verlet references hold every particle once: "wg" (all particles), else
    one gravel list ("gg", else "gw") and "ww"."""
    if "wg" in lists:
        return ["wg"]
    return [n for n in ("gg", WALLS) if n in lists][:1] + [n for n in ("ww",) if n in lists]


def stale(lists: dict, position, system: System):
    """True when a particle moved more than skin/2 since the last rebuild (Verlet check).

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
    every partner (:func:`search_pairs`), with them a cell search (:func:`cell_search_pairs`,
    cells of jax-md's size and capacity). The jax-md list keeps only its role as the Verlet
    reference (``reference_position``) and holds the allocation's candidate rows and cell
    capacity; jax-md's own update (a cell list over all particles for every species pair,
    or an N x N scatter) costs several times more than the searches. "gw" comes from
    :func:`wall_search`. ``gate``: the staging gate (:func:`jdem.staging.stage`); an ensemble
    passes one reduced over its members, without which ``vmap`` drops the staging.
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
        elif system.cell_list:
            cap = cl.cell_capacity
            idx, over = cell_search_pairs(name, position, radius, width, cap, system, gate)
        else:
            idx, over = search_pairs(name, position, radius, width, system)
        pairs, too_many = flat_list(name, idx, cl.pairs.shape[1], system, gate)
        out[name] = ContactList(cand, idx, cl.overflow | over | too_many, pairs, cl.cell_capacity)
    return out


def update(lists: dict, position, radius, system: System) -> dict:
    """Verlet update: rebuild every list if a particle moved more than skin/2."""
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


def remap_history(history, idx_old, idx_new, pad: int):
    """Carry per-slot contact history to new rows by partner id.

    Args:
      history: (n, C_old, 3) tangential displacements [m], one per old slot.
      idx_old: (n, C_old) partners of the old rows; idx_new: (n, C_new).
    Returns:
      (n, C_new, 3): each new slot holds the history of the same partner in the old
      rows, zero for a partner that is new. Contacts that ended already hold zeros.
    """
    match = (idx_new[:, :, None] == idx_old[:, None, :]) & (idx_new[:, :, None] < pad)
    # elementwise select-and-sum: XLA:CPU runs an einsum here as n tiny matmuls
    return jnp.sum(jnp.where(match[..., None], history[:, None], 0.0), axis=2)


def _pad_columns(a, width, value):
    extra = [(0, 0)] * a.ndim
    extra[1] = (0, width - a.shape[1])
    return jnp.pad(a, extra, constant_values=value)


def widen(lists_old: dict, lists_wide: dict, history: dict, system: System):
    """Move a chunk-start state onto wider lists without changing its contacts.

    ``lists_wide`` are freshly allocated lists with more capacity. Their candidate and pair
    rows and reference positions are replaced by the old ones (rows padded to the new widths),
    and the "gg" history is padded the same way: the state's contacts and its next rebuild
    are those of the old state, only with room to spare.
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
        if name == "gg":
            for key in [k for k in hist if k.startswith("gg")]:
                hist[key] = _pad_columns(hist[key], p_width, 0.0)
    return out, hist
