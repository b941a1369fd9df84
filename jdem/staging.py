"""Materialise intermediate arrays on XLA:CPU, where fusion would recompute them.

XLA fuses a producer into each of its consumers. When a per-pair quantity feeds a row sum, a
scatter and three vector components, or a packed mask feeds a population count and a
gather, the whole chain that computes it is then evaluated once per consumer and per
element of the consumer's output, in element-by-element code. :func:`stage` ends the fusion:
its arrays leave a ``lax.cond``, across which XLA cannot fuse, so consumers read them from
memory (measured: a water-water pass 2.4 x faster, docs/PERFORMANCE.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _times_one(a):
    return a if a.dtype == jnp.bool_ else a * jnp.ones((), a.dtype)


def stage(gate, *arrays):
    """``arrays`` unchanged, but materialised: the values leave a ``lax.cond``.

    ``gate`` is any traced bool that XLA cannot fold (its value does not matter: both
    branches return the arrays unchanged); ``None`` stages nothing. Under ``vmap`` with a
    batched gate the cond becomes a select of two equal values: correct, only without the
    staging, so an ensemble passes a gate reduced over its members.
    """
    if gate is None or not arrays:
        return arrays
    return jax.lax.cond(gate, lambda a: a, lambda a: jax.tree_util.tree_map(_times_one, a), arrays)
