"""ens_ab.py variant, on a tree with flat_take.patch applied: JAX's own gathers ``a[idx]``
instead of the patch's flat ones (T15; the flat gathers were dropped)."""

from jdem import forces

FLAT = forces.take


def _jax(a, idx):
    return a[idx]


def use(on):
    forces.take = _jax if on else FLAT
