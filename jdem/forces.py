"""Assemble the scene's interaction terms into one force function.

Only the terms in ``system.terms`` are traced (:data:`jdem.terms.TERMS`, each row with its
implementation), so a gravel-only scene has no water code in its jaxpr and a water-only scene
no rotation or contact history. Pairs come from the flat pair lists of :mod:`jdem.neighbors`
(each pair once, in row order): a pair's force is computed once, added to its row particle and
subtracted from its partner, and the partner sums of every list go through one segment sum
(exact antisymmetry, one scatter per step). Pillars are looked up in a candidate grid
(:func:`jdem.geometry.pillar_grid`), not tested densely.

XLA:CPU fuses a producer into each of its consumers, so a per-pair force consumed by
the segment sum and its operand layout, three components each, would be computed many
times over; the terms therefore *stage* (materialise) each list's per-pair forces
(:func:`jdem.staging.stage`) before they are consumed. Staging the gathered inputs or the
water pairs' geometry as well was measured slower.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jdem import rigid, terms
from jdem.batching import segment_sum
from jdem.contact import water
from jdem.contact.pairs import listed_pairs
from jdem.geometry import capsule_gap, cross, pillar_grid
from jdem.pytree import pytree_dataclass
from jdem.staging import stage
from jdem.system import KIND_NAMES, ROTATION, System


@pytree_dataclass
class Forces:
    """Result of one force evaluation (gravity excluded).

    force (N, 3) [N]; torque (n_gravel, 3) [N m] or None; history dict [m];
    wall_force (planes, 3) and pillar_force (pillars, 3), the particles' and logs' force on
    each wall [N]; pressure (n_water,) [Pa]; log_force, log_torque (n_logs, 3) on each log
    and about its centre [N, N m], None without logs.
    """

    force: jax.Array
    torque: jax.Array | None
    history: dict
    wall_force: jax.Array
    pillar_force: jax.Array
    pressure: jax.Array
    log_force: jax.Array | None = None
    log_torque: jax.Array | None = None


@pytree_dataclass
class LogSpheres:
    """The logs' chain spheres as the contact terms see them, flat over (log, sphere): centre
    and velocity (nl S, 3) [m, m/s], the log's angular velocity (nl S, 3) [rad/s], radius
    (nl S,) [m], the log's mass (nl S,) [kg], present (nl S,); arm (nl, S, 3): the sphere
    centres relative to their log's centre [m]; bodies: the :class:`jdem.state.Logs`;
    tip_a, tip_b (nl, 3): the ends of each log's axis segment, its end spheres' centres [m]:
    the log is within its capsule of that axis and the chain radius."""

    centre: jax.Array
    velocity: jax.Array
    omega: jax.Array
    radius: jax.Array
    mass: jax.Array
    present: jax.Array
    arm: jax.Array
    bodies: object
    tip_a: jax.Array
    tip_b: jax.Array


def log_spheres(logs) -> LogSpheres:
    """The chain spheres of :class:`jdem.state.Logs` ``logs`` at their current motion."""
    centre, velocity, arm = rigid.sphere_kinematics(
        logs.position, logs.orientation, logs.velocity, logs.omega, logs.offsets
    )
    n, s = logs.present.shape

    def per_sphere(a):
        return jnp.repeat(a, s, axis=0)

    return LogSpheres(
        centre.reshape(n * s, 3),
        velocity.reshape(n * s, 3),
        per_sphere(logs.omega),
        per_sphere(logs.radius),
        per_sphere(logs.mass),
        logs.present.reshape(n * s),
        arm,
        logs,
        *rigid.axis_ends(logs.position, logs.orientation, logs.offsets),
    )


@dataclasses.dataclass(frozen=True)
class Inputs:
    """What every term reads: positions x, velocities v [m, m/s], angular velocities w
    [rad/s] or None, the contact history, the contact lists, the particles, the parameters,
    the System, the staging gate, the ensemble's vmap axis (or None), the pillar grids and the
    logs' chain spheres (:class:`LogSpheres`, None without logs)."""

    x: jax.Array
    v: jax.Array
    w: jax.Array | None
    history: dict
    nbrs: dict
    p: object
    params: object
    system: System
    gate: jax.Array
    axis_name: str | None
    grids: dict
    logs: LogSpheres | None = None

    @functools.cached_property
    def water(self):
        """The water particles' positions, velocities and radii, (nw, 3), (nw, 3), (nw,)."""
        ng = self.system.n_gravel
        return self.x[ng:], self.v[ng:], self.p.radius[ng:]

    @functools.cached_property
    def water_logs(self) -> WaterLogPairs:
        """The water-log pairs of the "wl" list against the logs' capsules (the axis segment
        between the end spheres' centres, the chain radius), :class:`WaterLogPairs`."""
        b, s = self.logs.bodies, self.logs
        i, j, valid, i_sum, j_sum, _ = listed_pairs(self.nbrs, "wl", self.system.n_logs)
        gap, n, on_axis = capsule_gap(self.water[0][i], s.tip_a[j], s.tip_b[j], b.radius[j])
        gap = jnp.where(valid, gap, 1.0)
        lever = on_axis + b.radius[j][..., None] * n - b.position[j]
        v_point = b.velocity[j] + cross(b.omega[j], lever)
        # staged: fused into each consumer, the segment distance ran once per use
        staged = stage(self.gate, gap, n, lever, v_point)
        return WaterLogPairs(i, i_sum, j, j_sum, *staged)


class WaterLogPairs(NamedTuple):
    """Water-log pairs of the "wl" list: water index (gathers) and for segment sums
    (padding: dropped), log index the same; gap from the capsule's surface (P,) [m] (1 for
    padding), normal from the log to the water (P, 3), lever from the log's centre to the
    nearest surface point (P, 3) [m] and that point's velocity (P, 3) [m/s]."""

    i: jax.Array
    i_sum: jax.Array
    j: jax.Array
    j_sum: jax.Array
    gap: jax.Array
    n: jax.Array
    lever: jax.Array
    v_point: jax.Array


class Totals:
    """What the terms add up in one force evaluation (trace-time accumulator).

    ``add(key, values, idx)``: per-pair values (P, 3) summed onto particles ``idx`` (P,) (out
    of range: dropped) in sum ``key`` ("force" over all particles, "torque" over gravel), one
    segment sum per key at the end. Dense sums: f_gravel (ng, 3), f_water (nw, 3) [N], torque
    (ng, 3) [N m] or None, wall_force (planes, 3), pillar_force (pillars, 3) [N], the water
    particles' volume_loss (nw,) [m^3] and pressure (nw,) [Pa]; history by term key;
    log_f, log_t (nl S, 3): force and own torque on each chain sphere [N, N m], log_body_f,
    log_body_t (nl, 3): force and torque about the centre on each log [N, N m] (with logs).
    """

    def __init__(self, system: System, dtype):
        ng, nw = system.n_gravel, system.n_water
        self.f_gravel = jnp.zeros((ng, 3), dtype)
        self.f_water = jnp.zeros((nw, 3), dtype)
        self.torque = jnp.zeros((ng, 3), dtype) if system.has(ROTATION) else None
        self.wall_force = jnp.zeros((len(system.planes), 3), dtype)
        self.pillar_force = jnp.zeros((len(system.pillars), 3), dtype)
        self.history = {}
        self.pressure = jnp.zeros((nw,), dtype)
        self.volume_loss = None
        self.values, self.idx = {}, {}
        spheres = (system.n_logs * system.log_spheres, 3)
        self.log_f = jnp.zeros(spheres, dtype) if system.n_logs else None
        self.log_t = jnp.zeros(spheres, dtype) if system.n_logs else None
        bodies = (system.n_logs, 3)
        self.log_body_f = jnp.zeros(bodies, dtype) if system.n_logs else None
        self.log_body_t = jnp.zeros(bodies, dtype) if system.n_logs else None

    def add_log_bodies(self, force, torque):
        """Add forces (nl, 3) [N] and torques about the centres [N m] to the logs."""
        self.log_body_f = self.log_body_f + force
        self.log_body_t = self.log_body_t + torque

    def add_logs(self, force, torque):
        """Add per-sphere forces (nl S, 3) [N] and own torques [N m] (or None) to the logs."""
        self.log_f = self.log_f + force
        if torque is not None:
            self.log_t = self.log_t + torque

    def add(self, key, values, idx):
        self.values.setdefault(key, []).append(values)
        self.idx.setdefault(key, []).append(idx)

    def total(self, key, n, dtype):
        if key not in self.values:
            return jnp.zeros((n, 3), dtype)
        return segment_sum(jnp.concatenate(self.values[key]), jnp.concatenate(self.idx[key]), n)


def pillar_grids(system: System) -> dict:
    """Candidate grids of the scene's pillar contacts by their term's key (jdem.terms.TERMS):
    "gp" gravel, "wp" water on impermeable pillars, "wd" water on drag-only pillars, "lp" the
    logs' chain spheres (only those present); indices into the term's pillar subset."""
    grids = {}
    for t in terms.present(system, partner="pillar"):
        pillars = terms.pillar_subset(system, t.pillar_water)[1]
        kind = t.kinds[0]
        reach = system.log_radius if kind == "wood" else system.radius_max[KIND_NAMES.index(kind)]
        if pillars:
            grids[t.key] = pillar_grid(pillars, system.domain_lo, system.domain_hi, reach)
    return grids


def make_force_fn(system: System, axis_name=None):
    """Return ``force_fn(x, v, omega, history, nbrs, particles, params, gate=None, logs=None)
    -> Forces``; ``logs``: the :class:`jdem.state.Logs` at the evaluation (scenes with logs).

    The terms run by law (:mod:`jdem.terms`): gravel contacts; the water pressure in its two
    passes (volume loss, pressure, forces), wherever there is water; drag. ``gate``: a traced
    bool for :func:`jdem.staging.stage` (default: one made from ``x``); the step passes one
    that is shared by the members of an ensemble. ``axis_name``: the vmap axis of an ensemble
    (:func:`jdem.staging.on_listed`), else None.
    """
    ng, nw = system.n_gravel, system.n_water
    grids = pillar_grids(system)
    contact = terms.present(system, law="gravel-contact")
    pressure_terms = terms.present(system, law="water-pressure")
    drag = terms.present(system, law="drag")

    def force_fn(x, v, w, history, nbrs, p, params, gate=None, logs=None) -> Forces:
        dtype = x.dtype
        if gate is None:  # a scene of logs alone has no particle to make it from
            gate = x[0, 0] == x[0, 0] if x.shape[0] else params.dt == params.dt
        spheres = log_spheres(logs) if system.n_logs else None
        c = Inputs(x, v, w, history, nbrs, p, params, system, gate, axis_name, grids, spheres)
        out = Totals(system, dtype)
        for term in contact:
            term.force(term, c, out)
        if nw:
            out.volume_loss = jnp.zeros((nw,), dtype)
            second = [term.force(term, c, out) for term in pressure_terms]
            out.pressure = water.pressure(out.volume_loss, c.water[2], params.water.modulus)
            for forces in second:
                forces(out.pressure)
        for term in drag:
            term.force(term, c, out)
        force = jnp.concatenate([out.f_gravel, out.f_water]) + out.total("force", system.n, dtype)
        torque = out.torque
        if torque is not None:
            torque = torque + out.total("torque", ng, dtype)
        log_force = log_torque = None
        if system.n_logs:
            shape = spheres.arm.shape
            log_force, log_torque = rigid.body_load(
                out.log_f.reshape(shape), out.log_t.reshape(shape), spheres.arm
            )
            log_force, log_torque = log_force + out.log_body_f, log_torque + out.log_body_t
        return Forces(
            force, torque, out.history, out.wall_force, out.pillar_force, out.pressure,
            log_force, log_torque,
        )  # fmt: skip

    return force_fn
