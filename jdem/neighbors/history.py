"""Contact history across a rebuild: per-slot values carried to the new rows by partner id."""

from __future__ import annotations

import jax.numpy as jnp

from jdem.contact.gravel import ROLL_SUFFIX
from jdem.neighbors.species import WALLS, pad_value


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


def slot_histories(history: dict, lists) -> dict:
    """{history key: its list} of the histories held per pair-row slot of a list: "gg",
    "lg", "ll" and their rolling angles ("gw" is held per plane, the same at every rebuild)."""
    out = {}
    for key in history:
        name = key.removesuffix(ROLL_SUFFIX)
        if name in lists and name != WALLS:
            out[key] = name
    return out


def carry_history(history: dict, old: dict, new: dict, system) -> dict:
    """``history`` with every per-slot history moved from the rows of lists ``old`` to those of
    ``new`` (:func:`remap_history`)."""
    moved = {
        key: remap_history(history[key], old[name].idx, new[name].idx, pad_value(name, system))
        for key, name in slot_histories(history, new).items()
    }
    return {**history, **moved}
