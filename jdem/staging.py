"""Materialise intermediate arrays on XLA:CPU, where fusion would recompute them.

XLA fuses a producer into each of its consumers. When a per-pair quantity feeds a row sum, a
scatter and three vector components, or a packed mask feeds a population count and a
gather, the whole chain that computes it is then evaluated once per consumer and per
element of the consumer's output, in element-by-element code. :func:`stage` ends the fusion:
its arrays leave a ``lax.cond``, across which XLA cannot fuse, so consumers read them from
memory (measured: a water-water pass 2.4 x faster, benchmarks/speed.py --profile).

:func:`on_listed` evaluates a contact law on a long flat pair list's listed prefix only (its
padding comes last), inside a ``lax.switch`` that stages the results as well.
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


WHOLE = 4096
"""Lists of at most this many entries are evaluated whole by :func:`on_listed` (a shorter
threshold cost the mixed dam at N = 5,000; benchmarks/speed.py)."""

PREFIXES = 4
"""Prefix lengths :func:`on_listed` chooses among: 1/8, 1/4, 1/2 and all of the list."""


def on_listed(fn, gate, valid, *args, axis_name=None):
    """``fn(*args) -> (staged, rest)`` (tuples of arrays or None) on a flat list's per-entry
    ``args`` (leading axis P), with ``staged`` materialised.

    The listed entries (``valid``) come first and ``fn`` gives zeros for padding entries. On a
    list of more than :data:`WHOLE` entries ``fn`` runs on the shortest prefix of P / 8, P / 4,
    P / 2 or P entries that holds every listed one, chosen by one ``lax.switch`` (the rest
    are zeros): the work follows the listed entries, not the allocation (benchmarks/speed.py
    --profile); the switch materialises everything. A list of at most :data:`WHOLE` entries is
    :func:`stage`d with ``gate``. ``axis_name``: an ensemble's vmap axis, over which the
    listed count is reduced (the largest member's), so that the switch stays a switch under
    ``vmap``.
    """
    n = valid.shape[0]
    if n <= WHOLE:
        staged, rest = fn(*args)
        done = iter(stage(gate, *(a for a in staged if a is not None)))
        return tuple(None if a is None else next(done) for a in staged), rest
    listed = jnp.sum(valid, dtype=jnp.int32)
    if axis_name is not None:
        listed = jax.lax.pmax(listed, axis_name)
    lengths = [-(-n // 2**k) for k in range(PREFIXES - 1, 0, -1)] + [n]

    def prefix(length):
        def run(args):
            out = fn(*jax.tree_util.tree_map(lambda a: a[:length], args))
            pad = [(0, n - length)]
            return jax.tree_util.tree_map(lambda o: jnp.pad(o, pad + [(0, 0)] * (o.ndim - 1)), out)

        return run

    branch = jnp.sum(listed > jnp.asarray(lengths[:-1], jnp.int32))
    return jax.lax.switch(branch, [prefix(length) for length in lengths], args)
