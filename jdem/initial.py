"""The initial State of a scene: particles at rest in their initial contacts."""

from __future__ import annotations

from jdem import neighbors
from jdem.forces import ROLL_SUFFIX, pillar_grids
from jdem.state import Particles, State, healthy
from jdem.system import (
    GRAVEL_GRAVEL,
    GRAVEL_PILLAR,
    GRAVEL_WALL,
    ROLLING,
    ROTATION,
    TANGENTIAL,
    System,
)


def initial_state(system: System, centre, velocity, radius, mass, dtype) -> State:
    """State at rest in its initial contacts: zero history, lists allocated on the host.

    Args:
      centre, velocity: (N, 3) [m, m/s], gravel first; radius, mass: (N,) [m, kg].
      dtype: the scene precision's float dtype.
    """
    import jax.numpy as jnp

    ng = system.n_gravel
    x = jnp.asarray(centre, dtype)
    fns = neighbors.neighbor_fns(system)
    nbrs = neighbors.allocate(fns, x, jnp.asarray(radius, dtype), system)
    slots = {
        "gg": (GRAVEL_GRAVEL, lambda: nbrs["gg"].idx.shape[1]),
        "gw": (GRAVEL_WALL, lambda: len(system.planes)),
        "gp": (GRAVEL_PILLAR, lambda: pillar_grids(system)["gp"].width),
    }
    suffixes = [s for s, term in (("", TANGENTIAL), (ROLL_SUFFIX, ROLLING)) if system.has(term)]
    history = {
        key + suffix: jnp.zeros((ng, width(), 3), dtype)
        for key, (term, width) in slots.items()
        if system.has(term)
        for suffix in suffixes
    }
    rotation = system.has(ROTATION)
    particles = Particles(
        radius=jnp.asarray(radius, dtype),
        mass=jnp.asarray(mass, dtype),
        inertia=jnp.asarray(0.4 * mass[:ng] * radius[:ng] ** 2, dtype),
    )
    zeros = jnp.zeros_like(x)
    return State(
        position=x,
        velocity=jnp.asarray(velocity, dtype),
        force=zeros,
        omega=jnp.zeros((ng, 3), dtype) if rotation else None,
        torque=jnp.zeros((ng, 3), dtype) if rotation else None,
        history=history,
        nbrs=nbrs,
        wall_force=jnp.zeros((len(system.planes), 3), dtype),
        pillar_force=jnp.zeros((len(system.pillars), 3), dtype),
        pressure=jnp.zeros((system.n_water,), dtype),
        step=jnp.asarray(0, jnp.int32),
        health=healthy(),
        particles=particles,
    )
