"""The seed's initial state squeezed into sliding contact, for tests/test_staging.py and
tests/helpers/members_child.py (a helper, not a test module)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jdem import neighbors


def squeezed(scene, seed: int):
    """The scene's state with its gravel squeezed by 10 % about its centre onto the bed and the
    water moved 4 cm into it (gravel-gravel, gravel-wall and water-gravel contacts), with
    random velocities of 5 cm/s (``seed``) so that the contacts slide (tangential springs)."""
    system, ng = scene.system, scene.system.n_gravel
    x = np.array(scene.state.position)
    r = np.asarray(scene.state.particles.radius)
    x[:ng] = x[:ng].mean(0) + 0.9 * (x[:ng] - x[:ng].mean(0))
    x[:ng, 2] -= (x[:ng, 2] - r[:ng]).min() + 2e-4
    x[ng:, 0] += 0.04
    lists = neighbors.allocate(neighbors.neighbor_fns(system), x, r, system)
    v = np.random.default_rng(seed).normal(0.0, 0.05, x.shape)
    return scene.state.replace(position=jnp.asarray(x), velocity=jnp.asarray(v), nbrs=lists)
