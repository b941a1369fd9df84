"""Contacts gathered from the flat pair lists: pair indices, pair geometry, per-slot history."""

from __future__ import annotations

import jax.numpy as jnp

from jdem.geometry import safe_norm

DROPPED = 1 << 30
"""Segment index of padding pairs: out of range of every sum, so a segment sum drops it."""


def dot(a, b):
    """Dot product over the last axis."""
    return jnp.sum(a * b, -1)


def pair_geometry(x_i, x_j, valid):
    """Centre distance d [m] and unit normal n from j to i for gathered pairs."""
    dx = x_i - x_j
    d = safe_norm(dx)
    ok = valid & (d > 0)
    n = dx / jnp.where(ok, d, 1.0)[..., None]
    return d, n, ok


def listed_pairs(nbrs, name, pad):
    """Row and partner indices of list ``name``'s pairs for gathers (padding: 0), validity,
    the same indices for segment sums (padding: :data:`DROPPED`) and the history slots."""
    i, j, slot = nbrs[name].pairs
    valid = j < pad
    i_sum, j_sum = (jnp.where(valid, k, DROPPED) for k in (i, j))
    return jnp.where(valid, i, 0), jnp.where(valid, j, 0), valid, i_sum, j_sum, slot


def slot_gather(rows, slot):
    """Per-pair values of a per-slot array (n, C, 3), zero for padding pairs."""
    if rows is None:
        return None
    return rows.reshape(-1, rows.shape[-1]).at[slot].get(mode="fill", fill_value=0.0)


def slot_scatter(values, slot, like):
    """The per-slot array (n, C, 3) of per-pair ``values``, zero in unlisted slots."""
    if values is None:
        return None
    flat = jnp.zeros((like.shape[0] * like.shape[1], like.shape[2]), values.dtype)
    return flat.at[slot].set(values, mode="drop").reshape(like.shape)
