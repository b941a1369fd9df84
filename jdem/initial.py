"""The initial State of a scene: particles at rest in their initial contacts."""

from __future__ import annotations

from jdem import neighbors, terms
from jdem.contact.gravel import ROLL_SUFFIX
from jdem.forces import pillar_grids
from jdem.state import Logs, Particles, State, healthy
from jdem.system import ROLLING, ROTATION, TANGENTIAL, System


def _history_shape(term, system: System, nbrs, grids) -> tuple[int, ...]:
    """(rows, slots) of a contact term's history: a gravel particle's or a log's chain
    sphere's slots, by the term's partner."""
    rows = system.n_spheres if term.kinds[0] == "wood" else system.n_gravel
    partner = {
        "particle": lambda: nbrs[term.key].idx.shape[1],
        "plane": lambda: len(system.planes),
        "pillar": lambda: grids[term.key].width,
    }[term.partner]()
    return rows, partner


def initial_logs(logs: dict, dtype) -> Logs:
    """:class:`Logs` at their start (no force yet) from the host arrays of
    :func:`jdem.placement.place_logs`."""
    import jax.numpy as jnp

    n = logs["position"].shape[0]
    return Logs(
        position=jnp.asarray(logs["position"], dtype),
        orientation=jnp.asarray(logs["orientation"], dtype),
        velocity=jnp.asarray(logs["velocity"], dtype),
        omega=jnp.zeros((n, 3), dtype),
        force=jnp.zeros((n, 3), dtype),
        torque=jnp.zeros((n, 3), dtype),
        mass=jnp.asarray(logs["mass"], dtype),
        inertia=jnp.asarray(logs["inertia"], dtype),
        offsets=jnp.asarray(logs["offsets"], dtype),
        radius=jnp.asarray(logs["radius"], dtype),
        present=jnp.asarray(logs["present"], bool),
        impermeable=jnp.asarray(logs["impermeable"], bool),
    )


def initial_state(system: System, centre, velocity, radius, mass, dtype, logs=None) -> State:
    """State at rest in its initial contacts: zero history, lists allocated on the host.

    Args:
      centre, velocity: (N, 3) [m, m/s], gravel first; radius, mass: (N,) [m, kg].
      dtype: the scene precision's float dtype.
      logs: the host arrays of the logs (:func:`jdem.placement.place_logs`), or None.
    """
    import jax.numpy as jnp

    ng = system.n_gravel
    x = jnp.asarray(centre, dtype)
    bodies = None if logs is None else initial_logs(logs, dtype)
    fns = neighbors.neighbor_fns(system)
    points = neighbors.with_log_spheres(x, jnp.asarray(radius, dtype), bodies, system)
    nbrs = neighbors.allocate(fns, *points, system)
    grids = pillar_grids(system)
    suffixes = [s for s, term in (("", TANGENTIAL), (ROLL_SUFFIX, ROLLING)) if system.has(term)]
    history = {
        t.key + suffix: jnp.zeros(_history_shape(t, system, nbrs, grids) + (3,), dtype)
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
        logs=bodies,
    )
