"""The traced state of a run (Brax-style: System static, State traced)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jdem.pytree import pytree_dataclass

HEALTHY = 0
NOT_FINITE = 1
ESCAPED = 2
OVERFLOW = 3
HEALTH_REASONS = {
    OVERFLOW: "a neighbour list ran out of capacity (contacts were dropped)",
    NOT_FINITE: "has a non-finite position or velocity (NaN/inf)",
    ESCAPED: "left the domain",
}


@pytree_dataclass
class Particles:
    """Fixed per-particle properties; gravel first, then water.

    Attributes:
      radius: (N,) [m]. mass: (N,) [kg]. inertia: (n_gravel,) moment of inertia [kg m^2].
    """

    radius: jax.Array
    mass: jax.Array
    inertia: jax.Array


@pytree_dataclass
class Logs:
    """The logs' rigid-body state and fixed properties (docs/MODEL.md §6b), n_logs of them.

    Attributes:
      position, velocity: centre of mass (n_logs, 3) [m], [m/s].
      orientation: unit quaternion (w, x, y, z) body to space (n_logs, 4) [-]; body axis 3
        lies along the log.
      omega: space-frame angular velocity (n_logs, 3) [rad/s].
      force, torque: of the last evaluation, about the centre, gravity included (n_logs, 3)
        [N], [N m].
      mass (n_logs,) [kg]; inertia: principal moments (n_logs, 3) [kg m^2].
      offsets: body-frame centres of the chain spheres (n_logs, S, 3) [m]; radius: chain
        sphere radius (n_logs,) [m]; present (n_logs, S): false for a shorter chain's padding;
      impermeable (n_logs,): a pressure partner of water (docs/MODEL.md §6b), else drag only.
    """

    position: jax.Array
    orientation: jax.Array
    velocity: jax.Array
    omega: jax.Array
    force: jax.Array
    torque: jax.Array
    mass: jax.Array
    inertia: jax.Array
    offsets: jax.Array
    radius: jax.Array
    present: jax.Array
    impermeable: jax.Array

    def replace(self, **changes) -> Logs:
        return dataclasses.replace(self, **changes)


@pytree_dataclass
class State:
    """Everything that evolves.

    Attributes:
      position, velocity: (N, 3) [m], [m/s].
      force: (N, 3) total force of the last evaluation, gravity included [N].
      omega, torque: (n_gravel, 3) [rad/s], [N m], or None without rotation.
      history: dict of tangential displacements [m]: "gg" (n_gravel, C, 3) per pair slot,
        "gw" (n_gravel, planes, 3) per (particle, plane), "gp" (n_gravel, M, 3) per
        candidate-pillar slot (:class:`jdem.geometry.PillarGrid`); "_roll" keys hold
        rolling angles [rad]; empty without friction.
      nbrs: dict of :class:`jdem.neighbors.ContactList` ("gg", "ww", "wg", "gw"; the logs'
        "lg", "ll", "wl").
      wall_force: (planes, 3) force of the particles on each plane [N].
      pillar_force: (pillars, 3) force of the particles on each pillar [N].
      pressure: (n_water,) water-particle internal pressure [Pa].
      step: int32 step counter.
      health: (3,) int32 [first bad step or -1, particle index (-1: none), reason code]; the
        pure rollout also records a neighbour-list overflow here (reason OVERFLOW).
      particles: fixed per-particle properties.
      logs: :class:`Logs`, or None in a scene without logs; their contact histories are in
        ``history``, one row per chain sphere: "lw" per plane, "lp" per candidate-pillar slot,
        "lg" and "ll" per pair slot of their lists (gravel, other logs' chain spheres).
    """

    position: jax.Array
    velocity: jax.Array
    force: jax.Array
    omega: jax.Array | None
    torque: jax.Array | None
    history: dict
    nbrs: dict
    wall_force: jax.Array
    pillar_force: jax.Array
    pressure: jax.Array
    step: jax.Array
    health: jax.Array
    particles: Particles
    logs: Logs | None = None

    def replace(self, **changes) -> State:
        return dataclasses.replace(self, **changes)


def healthy():
    return jnp.asarray([-1, -1, HEALTHY], jnp.int32)
