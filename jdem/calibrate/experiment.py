"""One experiment of a fit: a scene, its packings, its measured series, and their prediction.

An :class:`Experiment` holds K members of one scene that differ only in the packing seeds of
their particle blocks (the jitter of the lattice and the shuffle of sizes) and of their blocks
of logs (where each log lies and points), stacked into one batched state, and the measured
series it is compared with. It compiles, once per shape:

- ``forward(states, thetas)``: the predicted series of M member rollouts (M = K, or a CMA-ES
  population x K), each with its own theta, as one ``vmap``ped program (spread over the
  devices: :func:`jdem.members.over_members`);
- ``jacobian(states, theta)``: the same for one theta with its forward-mode Jacobian
  (``jax.jacfwd``: P tangents ride along the scan, no trajectory memory);
- ``value_and_grad(states, theta)``: reverse mode through the checkpointed scan.

A *window* of w frames cuts the derivative every w frames: each window starts from the
current-theta trajectory's state with its gradient stopped (truncated backpropagation, SHAC),
so the tangents cannot grow for longer than a window; the values are those of the full run.

The prediction of a series is the ensemble mean over the members; the residual is
(mean - measured) / sigma. The rollout records only the profiles the series need
(:func:`jdem.observe.make_profiles_fn`, smooth with ``width``), never positions.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jdem import checked, neighbors, observe
from jdem.calibrate.spec import FitError
from jdem.data import OBSERVABLES
from jdem.integrate import ENSEMBLE_AXIS, make_rollout
from jdem.members import over_members
from jdem.scene import load_scene

SEED_STRIDE = 1000
"""Member k's packing seeds are the scene's seeds + k * SEED_STRIDE (k = 0: the scene itself)."""


def member_scenes(source, overrides: dict, members: int, first: int = 0):
    """``members`` scenes of ``source`` that differ only in their packing seeds.

    Member k (k = first, first + 1, ...) adds k * SEED_STRIDE to the seed of every particle
    block and every block of logs (where they lie and point); k = 0 is the scene as given.
    Members of one scene share the System (one compiled program).
    """
    base = load_scene(source, overrides)
    out = []
    for k in range(first, first + members):
        if k == 0:
            out.append(base)
            continue
        seeds = {
            f"{blocks}.{i}.seed": block["seed"] + SEED_STRIDE * k
            for blocks in ("particles", "logs")
            for i, block in enumerate(base.config[blocks])
        }
        out.append(load_scene(source, {**overrides, **seeds}))
    return out


def deposit_edges_at(x) -> np.ndarray:
    """Bin edges [m] centred on the measured positions ``x`` (M,) (midpoints between them)."""
    x = np.asarray(x, float)
    if len(x) == 1:
        raise ValueError("a deposit profile needs at least two positions")
    mid = 0.5 * (x[1:] + x[:-1])
    return np.concatenate([[x[0] - (mid[0] - x[0])], mid, [x[-1] + (x[-1] - mid[-1])]])


@dataclasses.dataclass(frozen=True)
class Target:
    """The measured values of an experiment, flattened: value and sigma (R,), and where each
    series sits in the flat vector (``slices``)."""

    value: np.ndarray
    sigma: np.ndarray
    slices: dict


class Experiment:
    """K packings of one scene against one set of measured series (see the module doc).

    Args:
      name: experiment name (reports, HDF5 groups).
      scenes: the member scenes (:func:`member_scenes`), same System.
      series: {id: Series} measured data (jdem.data); only points up to ``horizon`` [s]
        are kept (all when None).
      space: the fit's ParameterSpace.
      width: smoothing length [m] of the capture profiles (None: exact, no gradient).
      weight: multiplies the experiment's squared residuals in the loss.
      offsets: {series id: value} added to the prediction of a series (its units), e.g. the
        particle radius between the water front's centres and the measured surface.
    """

    def __init__(
        self,
        name,
        scenes,
        series: dict,
        space,
        width=None,
        weight=1.0,
        horizon=None,
        offsets=None,
    ):
        self.name, self.space, self.width, self.weight = name, space, width, float(weight)
        self.offsets = dict(offsets or {})
        self.scene = scenes[0]
        self.system = self.scene.system
        self.base_params = self.scene.params
        self.states = checked.stack([s.state for s in scenes], self.system)
        self.members = len(scenes)
        unknown = sorted(set(self.offsets) - set(series))
        if unknown:
            raise FitError(
                f"experiment {name!r}: offset.{unknown[0]}: no such series (the fitted series "
                f"are {', '.join(series)})"
            )
        self.series = _within(series, horizon)
        if not self.series:
            first = min(_first_time(s) for s in series.values())
            raise FitError(
                f"experiment {name!r}: horizon = {horizon!r} s is before every measured point "
                f"(the first is at t = {first:.4g} s)"
            )
        cannot = unavailable(self.scene, self.series)
        if cannot:
            raise FitError(f"experiment {name!r}: {cannot}")
        self.frame_dt = self.system.stride * self.scene.dt
        for sid, s in self.series.items():  # the profiles exist once per frame only
            coarse = s.coordinate_name == "time" and observe.sampling_problem(
                sid, s.coordinate, self.frame_dt, self.scene.dt
            )
            if coarse:
                raise FitError(f"experiment {name!r}: {coarse}")
        t_last = max(_last_time(s) for s in self.series.values())
        self.n_frames = max(1, math.ceil(t_last / self.frame_dt - 1e-9))
        self.target = _flatten(self.series)
        self._record = self._make_record()
        self._compiled = {}

    def set_width(self, width):
        """Compare profiles smoothed over ``width`` [m] (None: exact) from now on."""
        if width != self.width:
            self.width = width
            self._record = self._make_record()
            self._compiled = {}

    @property
    def horizon(self) -> float:
        """Simulated time of each member rollout [s]."""
        return self.n_frames * self.frame_dt

    @property
    def size(self) -> int:
        return len(self.target.value)

    def _make_record(self):
        """record(state) -> {profile or series id: value}: the shared profiles by name, those
        of a deposit profile or a located series (its own bins or place) by series id."""
        own = {sid for sid, s in self.series.items() if _own_record(s)}
        names = sorted({OBSERVABLES[s.observable].profile for s in self.series.values()})
        plain = [n for n in names if n != "deposit_height" and n not in observe.LOCATED]
        fns = {"": observe.make_profiles_fn(self.scene, self.width, plain)} if plain else {}
        for sid in own:
            s = self.series[sid]
            profile = OBSERVABLES[s.observable].profile
            if s.observable == "deposit_height":
                edges = deposit_edges_at(s.coordinate)
                fns[sid] = observe.make_profiles_fn(self.scene, self.width, [profile], edges)
            else:
                fns[sid] = observe.make_profiles_fn(self.scene, self.width, [profile], at=_at(s))

        def record(state, params=None):
            out = {}
            for key, fn in fns.items():
                for name, value in fn(state).items():
                    out[key or name] = value
            return out

        return record

    def _predict(self, rec0, rec):
        """Flat predictions (R,) of one member from its records at t = 0 and at each frame."""
        rec = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), rec0, rec)
        times = jnp.arange(self.n_frames + 1) * self.frame_dt
        out = []
        for sid, s in self.series.items():
            profile, comp = OBSERVABLES[s.observable].profile, OBSERVABLES[s.observable].component
            if s.observable == "deposit_height":
                at = jnp.asarray(s.time, times.dtype)
                out.append(jax.vmap(lambda col, at=at: jnp.interp(at, times, col), 1)(rec[sid]))
                continue
            if _own_record(s):  # a located series: its one place
                values = rec[sid][:, 0]
            else:
                values = rec[profile] if comp is None else rec[profile][:, comp]
            at = jnp.asarray(s.coordinate, times.dtype)
            out.append(jnp.interp(at, times, values) + self.offsets.get(sid, 0.0))
        return jnp.concatenate(out)

    def _rollout(self, window):
        """member(state, params) -> (final state, records) with the derivative cut every
        ``window`` frames (None: never)."""
        w = self.n_frames if window is None else max(1, min(window, self.n_frames))
        n_win, rest = divmod(self.n_frames, w)
        full = make_rollout(self.system, w, record=self._record, axis_name=ENSEMBLE_AXIS)
        tail = make_rollout(self.system, rest, record=self._record, axis_name=ENSEMBLE_AXIS)

        def member(state, params):
            def body(s, _):
                return full(jax.lax.stop_gradient(s), params)

            s, rec = jax.lax.scan(body, state, None, length=n_win)
            rec = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), rec)
            if rest:
                s, more = tail(jax.lax.stop_gradient(s), params)
                rec = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), rec, more)
            return s, rec

        return member

    def _member_prediction(self, window):
        rollout = self._rollout(window)

        def predict(state, theta):
            params = self.space.to_params(theta, self.base_params)
            final, rec = rollout(state, params)
            pred = self._predict(self._record(state), rec)
            return pred, (final.health, neighbors.overflowed(final.nbrs))

        return predict

    def residuals(self, member_predictions):
        """Weighted residuals (R,) of the ensemble mean of (K, R) member predictions."""
        xp = jnp if isinstance(member_predictions, jax.Array) else np
        mean = xp.mean(member_predictions, axis=0)
        return math.sqrt(self.weight) * (mean - self.target.value) / self.target.sigma

    def compiled(self, kind: str, window=None):
        """The jitted function ``kind`` ("forward", "jacobian", "value_and_grad")."""
        key = (kind, window)
        if key not in self._compiled:
            self._compiled[key] = jax.jit(self._build(kind, window))
        return self._compiled[key]

    def _build(self, kind, window):
        predict = self._member_prediction(window)
        batched = over_members(predict, (0, 0), ENSEMBLE_AXIS)
        shared = over_members(predict, (0, None), ENSEMBLE_AXIS)
        if kind == "forward":
            return batched
        if kind == "jacobian":

            def jacobian(states, theta):
                def f(th):
                    pred, aux = shared(states, th)
                    return pred, (pred, aux)

                jac, (pred, aux) = jax.jacfwd(f, has_aux=True)(theta)
                return pred, jac, aux

            return jacobian
        if kind == "value_and_grad":

            def loss(theta, states):
                pred, aux = shared(states, theta)
                r = self.residuals(pred)
                return 0.5 * jnp.sum(r * r), (pred, aux)

            def value_and_grad(states, theta):
                (value, (pred, aux)), grad = jax.value_and_grad(loss, has_aux=True)(theta, states)
                return pred, value, grad, aux

            return value_and_grad
        raise ValueError(f"unknown kind {kind!r}")

    def tiled_states(self, copies: int):
        """The member states repeated ``copies`` times: (copies * K, ...), candidate-major."""
        return jax.tree_util.tree_map(
            lambda a: jnp.tile(a, (copies,) + (1,) * (a.ndim - 1)), self.states
        )


def unavailable(scene, series: dict) -> str:
    """Why ``scene`` cannot produce the observable of one of ``series`` ("" if it can)."""
    have = observe.available_profiles(scene)
    for sid, s in series.items():
        if s.at is not None:
            try:
                observe.make_profiles_fn(
                    scene, names=[OBSERVABLES[s.observable].profile], at=_at(s)
                )
            except ValueError as err:
                return f"series {sid!r}: {err}"
        elif OBSERVABLES[s.observable].profile not in have:
            return (
                f"series {sid!r} measures {s.observable!r}, which scene {scene.name!r} cannot "
                f"produce (it gives: {', '.join(have) or 'nothing'}; captured_fraction and "
                "outflow_volume need a dam line, pillar_force_x pillars, end_wall_force_x a "
                "downstream wall, water_front water, "
                "deposit_height gravel, the log profiles logs and a dam line)"
            )
    return ""


def _at(s) -> dict:
    """The ``at`` of :func:`jdem.observe.make_profiles_fn` for located series ``s``: its one
    place (a (1,) gauge or section x, a (1, 2) size class)."""
    return {OBSERVABLES[s.observable].profile: np.asarray(s.at, float)[None]}


def _own_record(s) -> bool:
    """Whether series ``s`` needs a record of its own (a deposit profile's bins, a place)."""
    return s.observable == "deposit_height" or s.at is not None


def _first_time(s) -> float:
    return float(s.time) if s.observable == "deposit_height" else float(np.min(s.coordinate))


def _last_time(s) -> float:
    return float(s.time) if s.observable == "deposit_height" else float(np.max(s.coordinate))


def _within(series: dict, horizon) -> dict:
    """The series restricted to points at times <= horizon (a series with none is dropped)."""
    if horizon is None:
        return dict(series)
    out = {}
    for sid, s in series.items():
        if s.observable == "deposit_height":
            if s.time <= horizon + 1e-12:
                out[sid] = s
            continue
        keep = np.asarray(s.coordinate) <= horizon + 1e-12
        if keep.any():
            out[sid] = dataclasses.replace(
                s,
                coordinate=np.asarray(s.coordinate)[keep],
                value=np.asarray(s.value)[keep],
                sigma=np.asarray(s.sigma)[keep],
            )
    return out


def _flatten(series: dict) -> Target:
    values, sigmas, slices, start = [], [], {}, 0
    for sid, s in series.items():
        n = len(s.value)
        values.append(np.asarray(s.value, float))
        sigmas.append(np.asarray(s.sigma, float))
        slices[sid] = slice(start, start + n)
        start += n
    return Target(np.concatenate(values), np.concatenate(sigmas), slices)
