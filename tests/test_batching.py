"""The flat batch rule of jdem.batching.segment_sum: under vmap (an ensemble) it must give what
``jax.ops.segment_sum`` gives per member, drop the same out-of-range indices, nest, and keep
forward- and reverse-mode derivatives (float64, so that any difference is a wrong index and
not rounding)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jdem.batching import segment_sum
from jdem.precision import set_precision

N_SEG, ROWS, MEMBERS = 7, 40, 4


@pytest.fixture(scope="module")
def batch():
    set_precision("float64")
    rng = np.random.default_rng(3)
    values = jnp.asarray(rng.normal(size=(MEMBERS, ROWS, 3)), jnp.float64)
    # indices below 0 and at or above N_SEG (padding, jdem.contact.pairs.DROPPED) are dropped
    idx = rng.integers(-2, N_SEG + 2, size=(MEMBERS, ROWS)).astype(np.int32)
    idx[0, 0] = 1 << 30
    return values, jnp.asarray(idx)


def _by_member(values, idx):
    """The per-member sums written out with NumPy, (members, N_SEG, 3)."""
    values, idx = np.asarray(values), np.asarray(idx)
    out = np.zeros((values.shape[0], N_SEG, 3))
    for k in range(values.shape[0]):
        for row, i in enumerate(idx[k]):
            if 0 <= i < N_SEG:
                out[k, i] += values[k, row]
    return out


def test_batched_sums_are_each_members_sum(batch):
    values, idx = batch
    expected = _by_member(values, idx)
    got = jax.jit(jax.vmap(lambda v, i: segment_sum(v, i, N_SEG)))(values, idx)
    np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-13)
    shared_idx = jax.vmap(lambda v: segment_sum(v, idx[1], N_SEG))(values)
    np.testing.assert_allclose(
        shared_idx, _by_member(values, jnp.broadcast_to(idx[1], idx.shape)), rtol=1e-13, atol=1e-13
    )
    shared_values = jax.vmap(lambda i: segment_sum(values[2], i, N_SEG))(idx)
    np.testing.assert_allclose(
        shared_values,
        _by_member(jnp.broadcast_to(values[2], values.shape), idx),
        rtol=1e-13,
        atol=1e-13,
    )
    nested = jax.vmap(jax.vmap(lambda v, i: segment_sum(v, i, N_SEG)))(
        values.reshape(2, 2, ROWS, 3), idx.reshape(2, 2, ROWS)
    )
    np.testing.assert_allclose(nested.reshape(expected.shape), expected, rtol=1e-13, atol=1e-13)


def test_batched_sums_keep_both_derivatives(batch):
    values, idx = batch

    def loss(sum_fn):
        return lambda v, i: jnp.sum(jnp.sin(sum_fn(v * v, i)) * jnp.arange(N_SEG)[:, None])

    ours = loss(lambda v, i: segment_sum(v, i, N_SEG))
    plain = loss(lambda v, i: jax.ops.segment_sum(v, i, num_segments=N_SEG))
    for fn in (jax.grad, lambda f: lambda v, i: jax.jvp(lambda u: f(u, i), (v,), (v,))[1]):
        np.testing.assert_allclose(
            jax.vmap(fn(ours))(values, idx), jax.vmap(fn(plain))(values, idx), rtol=1e-12
        )
    # reverse mode through the vmapped sum (the calibration's ensemble gradient)
    np.testing.assert_allclose(
        jax.grad(lambda v: jnp.sum(jax.vmap(ours)(v, idx)))(values),
        jax.grad(lambda v: jnp.sum(jax.vmap(plain)(v, idx)))(values),
        rtol=1e-12,
    )
