"""Brute-force pair search: every row against every partner, on packed row masks.

A row's kept partners are found from a bit mask packed 32 columns to a word
(:func:`pack_rows`) by population counts (:func:`select_columns`), with no sort, scan or
scatter; the cell search (:mod:`jdem.neighbors.cells`) selects its pairs the same way.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jdem.geometry import capsule_distance
from jdem.neighbors.species import EACH_PAIR_ONCE, lowest_partner, rows_and_partners
from jdem.staging import stage
from jdem.system import System

WORD = 32
"""Bits per word of the packed row masks of :func:`select_columns`."""


def exclusive_prefix(counts):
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
    before, count = exclusive_prefix(counts)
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


def _near_words(xr, rr, xp, rp, name, system: System, gate):
    """Packed mask (n_rows, ceil(m / 32)) of list ``name``'s pairs with d < r_i + r_j + skin
    (and each pair once, :func:`jdem.neighbors.species.lowest_partner`). The test runs as one
    elementwise kernel on a (rows, words, 32) layout, staged, then packs (a reduction that
    would otherwise run the test itself element by element)."""
    skin = system.skin
    m = xp.shape[0]
    per_row = -(-m // WORD)
    extra = per_row * WORD - m
    far = jnp.asarray(np.finfo(np.float32).max / 4, xp.dtype)
    xp = jnp.pad(xp, ((0, extra), (0, 0)), constant_values=far).reshape(per_row, WORD, 3)
    rp = jnp.pad(rp, (0, extra)).reshape(per_row, WORD)
    d2 = sum((xr[:, None, None, k] - xp[None, :, :, k]) ** 2 for k in range(3))
    reach = rr[:, None, None] + rp[None] + skin
    near = d2 < reach * reach
    if name in EACH_PAIR_ONCE:
        partner = jnp.arange(per_row * WORD).reshape(per_row, WORD)
        near = near & (partner[None] > lowest_partner(name, system)[:, None, None])
    shifts = jnp.arange(WORD, dtype=jnp.uint32)
    (bits,) = stage(gate, near.astype(jnp.uint32) << shifts)
    return jnp.sum(bits, -1, dtype=jnp.uint32)


def search_pairs(name, position, radius, width: int, system: System):
    """Pair rows (n_rows, width) of list ``name`` by testing every row against every partner.

    Each kept pair has d < r_i + r_j + skin, each pair once
    (:func:`jdem.neighbors.species.lowest_partner`); rows list partners in index order (as
    :func:`jdem.neighbors.lists.derive_pairs` does from jax-md's brute-force candidates).
    Returns the rows and an overflow flag (a row with more than ``width``).
    """
    rows, partners = rows_and_partners(name, system)
    xp, rp = position[partners], radius[partners]
    gate = position[0, 0] == position[0, 0]
    words = _near_words(position[rows], radius[rows], xp, rp, name, system, gate)
    (words,) = stage(gate, words)  # else fused into each of its consumers
    column, count = select_columns(words, width, xp.shape[0])
    return column, jnp.any(count > width)


def water_log_pairs(position, radius, width: int, system: System):
    """Pair rows (n_water, width) of "wl": per water particle, the logs whose capsule (the
    axis segment between the end chain spheres' centres, the chain radius) it can touch
    before the next rebuild, gap < r_w + skin (each point moves less than skin / 2, and a
    capsule's axis no more than its end spheres). ``position``, ``radius``: the points of
    :func:`jdem.neighbors.species.with_log_spheres`. Returns the rows and an overflow flag."""
    ng, n, s = system.n_gravel, system.n, system.log_spheres
    ends = position[n:].reshape(system.n_logs, s, 3)  # a shorter chain's padding: its last
    gap, _, _ = capsule_distance(position[ng:n], ends[:, 0], ends[:, -1], radius[n::s])
    near = gap < radius[ng:n, None] + system.skin
    column, count = select_columns(pack_rows(near), width, system.n_logs)
    return column, jnp.any(count > width)


def search_log_pairs(name, position, radius, width: int, system: System):
    """Pair rows of a logs' list (:data:`jdem.neighbors.species.LOG_LISTS`) by brute force:
    :func:`water_log_pairs` for "wl", :func:`search_pairs` for the chain spheres' "lg", "ll"."""
    if name == "wl":
        return water_log_pairs(position, radius, width, system)
    return search_pairs(name, position, radius, width, system)
