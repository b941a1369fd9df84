"""Velocity-Verlet time stepping, scanned rollouts and checkpointing.

``step(state, params) -> state`` is pure. A *chunk* is ``n_frames`` output frames of
``system.stride`` steps each, run by nested ``lax.scan``; the inner scan is
wrapped in ``jax.checkpoint`` so reverse-mode memory grows like frames + stride
(about sqrt(T) when stride ~ sqrt(T)), not like T. The contact lists are part of the
state (candidates, their reference positions and the pair rows), so a chunk's result
depends only on its start state: ``--resume`` restores that state exactly, and an
overflow replay restarts from it on wider rows (:func:`jdem.neighbors.widen`). Lists are
rebuilt only when the Verlet check asks for it, never just because a call starts.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jdem import neighbors, rigid
from jdem.forces import make_force_fn
from jdem.members import over_members
from jdem.pytree import pytree_dataclass
from jdem.state import ESCAPED, NOT_FINITE, OVERFLOW, State
from jdem.system import ROLLING, ROTATION, TANGENTIAL, System
from jdem.validate import Checked, ParamsError


@pytree_dataclass
class Frames:
    """Recorded output, one leading axis of length F (frames).

    time (F,) [s]; step (F,); position, velocity (F, N, 3) [m, m/s]; omega (F, n_gravel, 3)
    [rad/s] or None; wall_force (F, planes, 3) and pillar_force (F, pillars, 3) [N];
    pressure (F, n_water) [Pa]; the logs' centre, orientation (unit quaternion w, x, y, z,
    body to space), velocity and angular velocity (F, n_logs, 3 or 4) [m, -, m/s, rad/s], or
    None without logs.
    """

    time: jax.Array
    step: jax.Array
    position: jax.Array
    velocity: jax.Array
    omega: jax.Array | None
    wall_force: jax.Array
    pillar_force: jax.Array
    pressure: jax.Array
    log_position: jax.Array | None = None
    log_orientation: jax.Array | None = None
    log_velocity: jax.Array | None = None
    log_omega: jax.Array | None = None


def _update_lists(nbrs, history, x, radius, system: System, axis_name=None, gate=None, logs=None):
    """Rebuild the contact lists if stale and carry the per-slot histories over.

    One ``lax.cond`` around the whole rebuild: steps without a rebuild pay only for the
    Verlet displacement check. Under ``jax.vmap(..., axis_name=axis_name)`` (an ensemble) the
    predicate is reduced over the batch, so the cond stays a cond: every member is rebuilt
    when any needs it (a rebuild changes no force), instead of ``vmap`` turning the cond into
    a select that rebuilds every member at every step. ``gate``: the step's staging gate
    (:func:`_gate`), which the rebuild's own staging uses too. ``logs``: the logs at the
    step's positions (scenes with logs), whose chain spheres the logs' lists hold.
    """
    points, reach = neighbors.with_log_spheres(x, radius, logs, system)

    def rebuild(args):
        old, h = args
        new = neighbors.rebuild(old, points, reach, system, gate)
        return new, neighbors.carry_history(h, old, new, system)

    points = jax.lax.stop_gradient(points)  # the lists are integer structure: no tangent
    stale = _across(neighbors.stale(nbrs, points, system), axis_name)
    return jax.lax.cond(stale, rebuild, lambda args: args, (nbrs, history))


def _across(flag, axis_name=None):
    """``flag`` true for every member of an ensemble where it is true for any (reduced over
    ``axis_name``), so that a ``lax.cond`` on it stays a cond under ``vmap``."""
    if axis_name is None:
        return flag
    return jax.lax.psum(flag.astype(jnp.int32), axis_name) > 0


def _gate(state: State, axis_name=None):
    """A traced bool for :func:`jdem.forces.stage`, shared by the members of an ensemble
    so that staging survives ``vmap``."""
    return _across(state.step >= 0, axis_name)


def _health(state: State, position, velocity, system: System):
    """Record the first step with a non-finite or escaped particle, or a list overflow.

    The record is [step, particle (-1 for an overflow), reason]; it is kept once set. The
    logs' centres follow the particles' (log k is element N + k).
    """
    lo = jnp.asarray(system.domain_lo, position.dtype)
    hi = jnp.asarray(system.domain_hi, position.dtype)
    finite = jnp.all(jnp.isfinite(position) & jnp.isfinite(velocity), axis=1)
    inside = jnp.all((position >= lo) & (position <= hi), axis=1)
    n = position.shape[0]
    # the first bad particle by one integer min (one kernel; argmax and any would be two)
    first = jnp.min(jnp.where(finite & inside, n, jnp.arange(n, dtype=jnp.int32)), initial=n)
    any_bad = first < n
    reason = jnp.where(finite[jnp.minimum(first, n - 1)], ESCAPED, NOT_FINITE)
    overflow = neighbors.overflowed(state.nbrs)
    particle = jnp.where(any_bad, first, -1)
    reason = jnp.where(any_bad, reason, OVERFLOW).astype(jnp.int32)
    new = jnp.stack([state.step, particle, reason])
    record = (any_bad | overflow) & (state.health[0] < 0)
    return jnp.where(record, new, state.health)


def _logs_drift(logs, dt, moved):
    """The logs after the first half kick and the drift (docs/MODEL.md §6b): velocity and
    angular momentum kicked by the stored force and torque for dt / 2, centre moved, orientation
    turned by the free-rotor drift (:func:`jdem.rigid.drift_rotation`)."""
    inv_m = 1.0 / logs.mass[:, None]
    v_half = moved(logs.velocity, logs.velocity + 0.5 * dt * logs.force * inv_m)
    w_kick = rigid.kick(logs.orientation, logs.omega, logs.torque, logs.inertia, 0.5 * dt)
    q, w_half = rigid.drift_rotation(logs.orientation, w_kick, logs.inertia, dt)
    return logs.replace(
        position=moved(logs.position, logs.position + dt * v_half),
        orientation=moved(logs.orientation, q),
        velocity=v_half,
        omega=moved(logs.omega, w_half),
    )


def _logs_kick(logs, out, gravity, dt, moved):
    """The logs after the second half kick by the new force (gravity added) and torque."""
    force = out.log_force + logs.mass[:, None] * gravity
    v = logs.velocity + 0.5 * dt * force / logs.mass[:, None]
    w = rigid.kick(logs.orientation, logs.omega, out.log_torque, logs.inertia, 0.5 * dt)
    return logs.replace(
        velocity=moved(logs.velocity, v),
        omega=moved(logs.omega, w),
        force=force,
        torque=out.log_torque,
    )


def make_step(system: System, axis_name=None):
    """Return the pure velocity-Verlet ``step(state, params, prime=None) -> state``.

    ``axis_name``: the vmap axis of an ensemble (see :func:`make_ensemble_rollout`), else None.
    ``prime`` (traced bool, optional): where true the pass is of zero length: positions,
    velocities, history and step count stay, and only the forces of the current state are
    evaluated, as :func:`make_prime` does. A chunk primes this way (:func:`make_chunk`), so
    its program holds the force evaluation once.
    """
    force_fn = make_force_fn(system, axis_name)
    rotation = system.has(ROTATION)
    has_history = system.has(TANGENTIAL) or system.has(ROLLING)

    def step(state: State, params, prime=None) -> State:
        def moved(old, new):
            return new if prime is None else jnp.where(prime, old, new)

        p, dt = state.particles, params.dt
        inv_m = 1.0 / p.mass[:, None]
        v_half = moved(state.velocity, state.velocity + 0.5 * dt * state.force * inv_m)
        x = moved(state.position, state.position + dt * v_half)
        w_half = None
        if rotation:
            inv_i = 1.0 / p.inertia[:, None]
            w_half = moved(state.omega, state.omega + 0.5 * dt * state.torque * inv_i)
        logs = _logs_drift(state.logs, dt, moved) if system.n_logs else None
        gate = _gate(state, axis_name)
        nbrs, history = _update_lists(
            state.nbrs, state.history, x, p.radius, system, axis_name, gate, logs
        )
        out = force_fn(x, v_half, w_half, history, nbrs, p, params, gate, logs)
        if system.n_logs:
            logs = _logs_kick(logs, out, params.gravity, dt, moved)
        force = out.force + p.mass[:, None] * params.gravity
        v = moved(v_half, v_half + 0.5 * dt * force * inv_m)
        w = moved(w_half, w_half + 0.5 * dt * out.torque * inv_i) if rotation else None
        if has_history:
            history = jax.tree_util.tree_map(moved, history, out.history)
        state = state.replace(
            position=x,
            velocity=v,
            force=force,
            omega=w,
            torque=out.torque,
            history=history,
            nbrs=nbrs,
            wall_force=out.wall_force,
            pillar_force=out.pillar_force,
            pressure=out.pressure,
            step=state.step + (1 if prime is None else 1 - prime.astype(state.step.dtype)),
            logs=logs,
        )
        if system.n_logs:  # a log is checked as element N + its index
            x = jnp.concatenate([x, logs.position])
            v = jnp.concatenate([v, logs.velocity])
        return state.replace(health=_health(state, x, v, system))

    return step


def make_prime(system: System):
    """Return ``prime(state, params) -> state``: forces at the current state, history kept.

    Used once at step 0 so that the first half-kick uses the forces of the
    current parameters (which keeps gradients with respect to them exact).
    """
    force_fn = make_force_fn(system)

    def prime(state: State, params) -> State:
        p = state.particles
        out = force_fn(
            state.position, state.velocity, state.omega, state.history, state.nbrs, p, params,
            logs=state.logs,
        )  # fmt: skip
        logs = state.logs
        if system.n_logs:
            logs = logs.replace(
                force=out.log_force + logs.mass[:, None] * params.gravity, torque=out.log_torque
            )
        return state.replace(
            force=out.force + p.mass[:, None] * params.gravity,
            torque=out.torque,
            wall_force=out.wall_force,
            pillar_force=out.pillar_force,
            pressure=out.pressure,
            logs=logs,
        )

    return prime


def _frame(state: State, params) -> Frames:
    logs = state.logs
    return Frames(
        time=state.step.astype(state.position.dtype) * params.dt,
        step=state.step,
        position=state.position,
        velocity=state.velocity,
        omega=state.omega,
        wall_force=state.wall_force,
        pillar_force=state.pillar_force,
        pressure=state.pressure,
        log_position=None if logs is None else logs.position,
        log_orientation=None if logs is None else logs.orientation,
        log_velocity=None if logs is None else logs.velocity,
        log_omega=None if logs is None else logs.omega,
    )


def prime_at_start(state: State, params, system: System) -> State:
    """At step 0, evaluate the forces of the current parameters (identity afterwards)."""
    return jax.lax.cond(state.step == 0, make_prime(system), lambda s, _: s, state, params)


def make_rollout(
    system: System, n_frames: int, checkpoint: bool = True, record=None, axis_name=None
):
    """Return pure ``rollout(state, params) -> (state, frames)`` over ``n_frames`` frames.

    Each frame is ``system.stride`` steps; the frame records the state after them:
    ``record(state, params)`` (any pytree; default :class:`Frames`). A ``record`` that keeps
    only observables (:func:`jdem.observe.make_profiles_fn`) stores no (F, N, 3) positions, so a
    long differentiated run holds only its checkpoints. Differentiable in reverse mode
    (checkpointed inner scan) and forward mode.
    """
    step = make_step(system, axis_name)
    record = _frame if record is None else record

    def frame_steps(state, params):
        return jax.lax.scan(
            lambda s, _: (step(s, params), None), state, None, length=system.stride
        )[0]

    inner = jax.checkpoint(frame_steps) if checkpoint else frame_steps

    def rollout(state: State, params):
        state = prime_at_start(state, params, system)

        def body(s, _):
            s = inner(s, params)
            return s, record(s, params)

        return jax.lax.scan(body, state, None, length=n_frames)

    return rollout


def make_chunk(system: System, n_frames: int, record=None):
    """Return ``chunk(state, params, count) -> (state, frames)``: :func:`make_rollout` over at
    most ``n_frames`` frames, of which only the first ``count`` (traced) are stepped.

    The frames from ``count`` on repeat the final state's record. One compiled program
    serves every chunk length of a run (the host loop's last, shorter chunk included).
    A state at step 0 is primed by a zero-length pass of the step (``prime``), not by
    :func:`make_prime`: the program then holds the force evaluation once (1.2 s less
    compile for the seed scene), with the same frames.
    """
    step = make_step(system)
    record = _frame if record is None else record

    def frame_steps(state, params):
        """``system.stride`` steps, after one priming pass if the state is at step 0."""

        def body(carry):
            i, primed, s = carry
            return i + primed.astype(i.dtype), jnp.asarray(True), step(s, params, ~primed)

        start = (jnp.asarray(0, jnp.int32), state.step != 0, state)
        return jax.lax.while_loop(lambda c: c[0] < system.stride, body, start)[2]

    def chunk(state: State, params, count):
        def body(s, i):
            s = jax.lax.cond(i < count, frame_steps, lambda s, _: s, s, params)
            return s, record(s, params)

        return jax.lax.scan(body, state, jnp.arange(n_frames))

    return chunk


ENSEMBLE_AXIS = "ensemble"


def make_ensemble_rollout(
    system: System,
    n_frames: int,
    checkpoint: bool = True,
    record=None,
    batch_params: bool = False,
    devices=None,
):
    """:func:`make_rollout` over a batch of K states (leading axis), stepped as one program.

    ``states`` carry a leading member axis (different packings, or copies of one state);
    ``params`` are shared, or batched too when ``batch_params`` (a CMA-ES population). The
    members are spread over the devices (:func:`jdem.members.over_members`); those of one
    batch share one rebuild decision per step (:func:`_update_lists`; on several CPU devices
    each member has its own), and all share one row width (an overflow of any member widens
    all: :func:`jdem.checked.call`). ``devices``: the devices to spread over (default: all of
    ``jax.devices()``).
    """
    rollout = make_rollout(system, n_frames, checkpoint, record, axis_name=ENSEMBLE_AXIS)
    return over_members(rollout, (0, 0 if batch_params else None), ENSEMBLE_AXIS, devices)


@functools.lru_cache(maxsize=64)
def _compiled_step(system: System):
    step = make_step(system)
    jitted = jax.jit(lambda state, params: step(prime_at_start(state, params, system), params))
    return Checked(jitted, system)


def compiled_step(scene):
    """The jitted ``step(state, params) -> state`` of ``scene`` (a Scene, or its System),
    cached per System.

    Like a rollout, it first primes the forces when ``state.step == 0``, so stepping a
    scene's initial state directly uses the right first half-kick. Concrete ``params`` are
    checked first, and given the Scene their dt too, as in :func:`compiled_rollout`.
    """
    return _stable_dt(_compiled_step(getattr(scene, "system", scene)), scene)


@functools.lru_cache(maxsize=64)
def _compiled_rollout(system: System, n_frames: int, checkpoint: bool):
    return Checked(jax.jit(make_rollout(system, n_frames, checkpoint)), system)


class _StableDt:
    """A rollout or step that refuses a concrete ``params.dt`` above a scene's stable limit."""

    def __init__(self, fn, limit):
        self._fn, self._limit = fn, limit

    def __getattr__(self, name):
        return getattr(self._fn, name)

    def __call__(self, state, params):
        dt, lim = params.dt, self._limit
        if not isinstance(dt, jax.core.Tracer) and float(dt) > lim.dt:
            raise ParamsError(
                f"params.dt = {float(dt)!r}: above the stable limit {lim.dt:.4g} s of the "
                f"{lim.term} contact ({lim.detail}) at the scene's coefficients; use dt <= "
                f"{lim.dt:.4g}"
            )
        return self._fn(state, params)


def compiled_rollout(scene, n_frames: int, checkpoint: bool = True):
    """The jitted rollout of ``scene`` (a Scene, or its System), cached so loops never
    recompile.

    Concrete ``params`` are checked first (:func:`jdem.validate.validate_params`: structure,
    dtype, shape, finite, sign); under tracing the call goes straight to the jitted function.
    Given the Scene, a concrete ``params.dt`` above its stable limit (``scene.limit``) is
    refused as ``jdem run`` refuses it (unless the scene sets ``dt_check = false``); a System
    alone carries no limit to check against.
    """
    return _stable_dt(
        _compiled_rollout(getattr(scene, "system", scene), n_frames, checkpoint), scene
    )


def _stable_dt(fn, scene):
    """``fn`` with the dt check of ``scene``'s stable limit, if it is a Scene that checks dt."""
    limit = getattr(scene, "limit", None)
    if limit is None or not scene.config.get("dt_check", True):
        return fn
    return _StableDt(fn, limit)


compiled_rollout.cache_clear = _compiled_rollout.cache_clear


@functools.lru_cache(maxsize=64)
def compiled_chunk(system: System, n_frames: int):
    """The jitted :func:`make_chunk` (full frames), cached per System."""
    return jax.jit(make_chunk(system, n_frames))


@functools.lru_cache(maxsize=64)
def compiled_ensemble_rollout(
    system: System, n_frames: int, batch_params: bool = False, devices: int | None = None
):
    """The jitted :func:`make_ensemble_rollout` (full frames) on the first ``devices`` devices
    (default: all), cached per System."""
    chosen = None if devices is None else jax.devices()[:devices]
    return jax.jit(
        make_ensemble_rollout(system, n_frames, batch_params=batch_params, devices=chosen)
    )
