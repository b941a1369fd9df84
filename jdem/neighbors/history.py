"""Contact history across a rebuild: per-slot values carried to the new rows by partner id."""

from __future__ import annotations

import jax.numpy as jnp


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
