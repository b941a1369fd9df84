"""ens_ab.py variant: JAX's own batch rule for the particle sums (``jax.ops.segment_sum``
under ``vmap``) instead of jdem.batching's flat one (T15)."""

import jax

from jdem import forces

FLAT = forces.segment_sum


def _jax(values, idx, n):
    return jax.ops.segment_sum(values, idx, num_segments=n)


def use(on):
    forces.segment_sum = _jax if on else FLAT
