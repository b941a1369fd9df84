"""docs/bench/stop23/rollout_pairs.py variant: on_listed as first written in stop 24 (T16), the
list cut into blocks of 2,048 entries, each in a lax.cond that skips it when it holds only
padding ("tree" is then the one-switch prefix form).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop24 \
        python docs/bench/stop23/rollout_pairs.py seed 5000 200 8 blocks_variant
"""

import jax
import jax.numpy as jnp

from jdem import forces, staging

PREFIX = staging.on_listed


def _blocks(fn, gate, valid, *args, axis_name=None):
    n = valid.shape[0]
    blocks = max(1, n // 2048)
    if blocks == 1:
        return PREFIX(fn, gate, valid, *args, axis_name=axis_name)
    listed = jnp.sum(valid, dtype=jnp.int32)
    if axis_name is not None:
        listed = jax.lax.pmax(listed, axis_name)
    size = -(-n // blocks)
    outs = []
    for b in range(blocks):
        part = jax.tree_util.tree_map(lambda a, b=b: a[b * size : (b + 1) * size], args)
        shapes = jax.eval_shape(fn, *part)
        zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
        outs.append(jax.lax.cond(listed > b * size, lambda a: fn(*a), lambda a, z=zeros: z, part))
    return jax.tree_util.tree_map(lambda *o: jnp.concatenate(o), *outs)


def use(on):
    forces.on_listed = staging.on_listed = _blocks if on else PREFIX
