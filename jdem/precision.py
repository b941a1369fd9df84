"""The one documented float32/float64 switch (scene key ``precision`` or CLI ``--set``).

JAX fixes 64-bit support process-wide, so float64 must be chosen before arrays
are made; ``load_scene`` calls :func:`set_precision` first thing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def set_precision(name: str) -> None:
    """Enable 64-bit JAX types when ``name`` is "float64" (never disables it again)."""
    if name == "float64":
        jax.config.update("jax_enable_x64", True)


def dtype(name: str):
    return jnp.float64 if name == "float64" else jnp.float32
