"""The initial State of a scene: particles at rest in their initial contacts."""

from __future__ import annotations

from jdem import neighbors, terms
from jdem.contact.gravel import ROLL_SUFFIX
from jdem.forces import pillar_grids
from jdem.state import Particles, State, healthy
from jdem.system import ROLLING, ROTATION, TANGENTIAL, System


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
    grids = pillar_grids(system)
    width = {  # history slots per gravel particle, by the partner of each contact term
        "particle": lambda key: nbrs[key].idx.shape[1],
        "plane": lambda key: len(system.planes),
        "pillar": lambda key: grids[key].width,
    }
    suffixes = [s for s, term in (("", TANGENTIAL), (ROLL_SUFFIX, ROLLING)) if system.has(term)]
    history = {
        t.key + suffix: jnp.zeros((ng, width[t.partner](t.key), 3), dtype)
        for t in terms.present(system, law="gravel-contact")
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
