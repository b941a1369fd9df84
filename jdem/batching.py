"""Sums onto particle arrays by pair index that stay one flat sum when an ensemble batches them.

Under ``jax.vmap`` (K members stepped as one program,
:func:`jdem.integrate.make_ensemble_rollout`) ``jax.ops.segment_sum`` becomes a scatter with
a batch dimension: XLA:CPU then copies the values into a 4-d layout and builds (member,
index) pairs at every step. In the K = 8 seed step that was 361 of 1,545 µs on the 2-core
CPU (benchmarks/ensemble.py). The batch rule here offsets member k's indices by k × n instead
and sums every member's rows in one flat segment sum, as a single scene of K × n particles
does. Outside ``vmap`` it is ``jax.ops.segment_sum``. On other backends than the CPU the
batch rule is JAX's own: nothing was measured there, and a flat sum would hide the members'
independence from a batch sharded over devices.

Indices outside [0, n) are dropped, as ``jax.ops.segment_sum`` drops them. The derivative
is the same sum of the tangents (the sum is linear), written with ``jax.ops.segment_sum`` so
that reverse mode can transpose it. Gathers were tried the same way (``a[idx]`` from the
flat array at idx + k × n): the K = 8 seed batch ran
0.86-0.91 × as fast, so they stay JAX's.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def _sum(values, idx, n: int):
    return jax.ops.segment_sum(values, idx, num_segments=n)


def _jax_rule(fn, k, batched, *args):
    """JAX's own batching of ``fn``, for backends other than the CPU."""
    del k
    return jax.vmap(fn, in_axes=tuple(0 if b else None for b in batched))(*args), True


def _member_offsets(k: int, idx, n: int):
    """k x n for member k, shaped to broadcast against batched indices (k, P...)."""
    return (jnp.arange(k, dtype=idx.dtype) * n).reshape((k,) + (1,) * (idx.ndim - 1))


@functools.cache
def _batchable(n: int):
    """The sum onto ``n`` segments, with the flat batch rule."""

    @jax.custom_batching.custom_vmap
    def flat(values, idx):
        return _sum(values, idx, n)

    @flat.def_vmap
    def _rule(k, batched, values, idx):
        values_b, idx_b = batched
        if jax.default_backend() != "cpu":  # measured on XLA:CPU only: elsewhere JAX's rule
            return _jax_rule(lambda v, i: _sum(v, i, n), k, batched, values, idx)
        if not values_b:
            values = jnp.broadcast_to(values, (k,) + values.shape)
        if not idx_b:
            idx = jnp.broadcast_to(idx, (k,) + idx.shape)
        inside = (idx >= 0) & (idx < n)
        rows = jnp.where(inside, idx + _member_offsets(k, idx, n), k * n).reshape(-1)
        tail = values.shape[idx.ndim :]
        out = segment_sum(values.reshape((-1,) + tail), rows, k * n)
        return out.reshape((k, n) + tail), True

    return flat


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def segment_sum(values, idx, n: int):
    """Sum of ``values`` (P, ...) into ``n`` segments by ``idx`` (P,): (n, ...)."""
    return _batchable(n)(values, idx)


@segment_sum.defjvp
def _segment_sum_jvp(n, primals, tangents):
    values, idx = primals
    return segment_sum(values, idx, n), _sum(tangents[0], idx, n)
