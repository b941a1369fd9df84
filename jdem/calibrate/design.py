"""Experiment design: what a fit's data can tell, and which added measurement would tell the rest.

For a fit's experiments (a :class:`~jdem.calibrate.problem.Problem`: scenes, K packings each,
the parameter space) and a list of :class:`Candidate` measurements (any observable of
:data:`jdem.data.format.OBSERVABLES` at chosen times, places and instrument sigma), at theta:

- **the runs**: K packings (at least 3) of each experiment at theta and at theta +- ``step``
  along each axis (the runs of the fit's ensemble uncertainty, step 0.3 in theta), every
  candidate series of an experiment recorded by the same runs (:func:`member_series`). No
  forward-mode tangents: inside a scene's trust horizon they are exact per packing, but they
  differ from packing to packing far more than their mean, and far more than the central
  differences that judge the fit (docs/CALIBRATION.md, "Experiment design"): the design would
  predict information that no fit then measures;
- **the information** of a set of series is the one the fit's ensemble uncertainty would
  report (:func:`assess`: :func:`jdem.calibrate.uncertainty.from_member_residuals` on the
  residuals a fit would compare, :func:`weighted`): the Jacobian of the packings' mean, less the
  part its difference noise adds, and the sandwich covariance of the realisations, so the
  packings' spread over time and across series enters as P x P matrices (no T x T sample
  covariance is inverted, which with fewer packings than samples would overstate the
  information many times over), with its jackknife standard error over the packings. A
  coefficient is identified by a set as the fit decides it
  (:func:`jdem.calibrate.uncertainty.established`): its information at least 2 standard errors
  above zero and its 95 % interval narrower than its box;
- :func:`smallest_set`: the current data's information, then greedily the candidate that
  identifies the most coefficients (ties: the most identified eigen-directions, then the
  largest sum of their log information), until all are identified or no candidate adds any,
  then every chosen one whose removal keeps the count dropped again. A coefficient that no set
  found identifies is named, with its information with the best set (each series adds its
  noise as well as its slope: adding every candidate can identify less than a few of them do).

The candidates: :func:`parse_candidates` reads a candidates file (``[[candidate]]`` tables,
docs/FIT.md), :func:`default_candidates` gives a set of lab measurements for a fit without one,
and :func:`check` refuses what an experiment cannot measure before anything is compiled.
:func:`table` and :func:`figure` show a report (``jdem design``).

Cost, in forward-run equivalents: (2 P + 1) K member runs per experiment, whatever the number of
candidates.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jdem import neighbors, observe
from jdem.calibrate.experiment import deposit_edges_at
from jdem.calibrate.uncertainty import (
    IDENTIFIED_LABEL,
    JACKKNIFE_GROUPS,
    from_member_residuals,
    quantile_95,
)
from jdem.data.errors import FieldError
from jdem.data.format import OBSERVABLES, place_of
from jdem.integrate import ENSEMBLE_AXIS, make_rollout
from jdem.members import over_members
from jdem.system import GRAVEL


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One measurement: ``observable`` (a key of OBSERVABLES) of experiment ``experiment``.

    times: sampling times [s] (a deposit profile: its one time); sigma: the instrument's one
    standard deviation [the observable's units], a scalar or one per sample; place: a located
    observable's place (a gauge or section x [m], or a size class (d_min, d_max) [m]); for a
    deposit profile its positions x [m]. ``label``: for the table (default built from these).
    """

    experiment: str
    observable: str
    times: tuple
    sigma: float | tuple
    place: float | tuple | None = None
    label: str = ""

    def __post_init__(self):
        what = self.label or f"{self.experiment}:{self.observable}"  # its place is unchecked
        obs = OBSERVABLES.get(self.observable)
        if obs is None:
            raise ValueError(
                f"candidate observable = {self.observable!r}: unknown; known: "
                f"{', '.join(OBSERVABLES)}"
            )
        times = np.atleast_1d(np.asarray(self.times, float))
        if not len(times) or np.any(np.diff(times) <= 0) or np.any(times < 0):
            raise ValueError(f"candidate {what}: times = {self.times!r}: increasing, >= 0")
        if obs.coordinate_name == "x" and len(times) != 1:
            raise ValueError(f"candidate {what}: a profile along x is measured at one time")
        sigma = np.asarray(self.sigma, float)
        if np.any(~np.isfinite(sigma)) or np.any(sigma <= 0):
            raise ValueError(f"candidate {what}: sigma = {self.sigma!r}: must be > 0")
        if obs.coordinate_name == "x":
            x = None if self.place is None else np.atleast_1d(np.asarray(self.place, float))
            if x is None or len(x) < 2 or np.any(np.diff(x) <= 0) or not np.all(np.isfinite(x)):
                raise ValueError(
                    f"candidate {what}: place = {self.place!r}: give the deposit "
                    "profile's positions x [m], at least two, increasing"
                )
            object.__setattr__(self, "place", tuple(float(v) for v in x))
        else:
            try:
                place = place_of(self.observable, self.place)
            except FieldError as err:
                why = f"place = {err.value!r}: {err.why}"
                raise ValueError(f"candidate {what}: {why}") from None
            object.__setattr__(self, "place", place)
        if sigma.ndim > 1 or (sigma.ndim == 1 and len(sigma) != self.size()):
            raise ValueError(
                f"candidate {what}: sigma = {self.sigma!r}: one number, or one per sample "
                f"({self.size()})"
            )

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        place = self.place
        if place is None:
            where = ""
        elif OBSERVABLES[self.observable].coordinate_name == "x":
            t = float(np.atleast_1d(self.times)[0])
            where = f" at t = {t:g} s, x = {place[0]:g}..{place[-1]:g} m ({len(place)})"
        elif isinstance(place, tuple):
            where = f" in [{place[0]:g}, {place[1]:g}) m"
        else:
            where = f" at x = {place:g} m"
        return f"{self.experiment}:{self.observable}{where}"

    @property
    def profile(self) -> str:
        return OBSERVABLES[self.observable].profile

    def size(self) -> int:
        """Samples in the series."""
        if OBSERVABLES[self.observable].coordinate_name == "x":
            return len(np.atleast_1d(self.place))
        return len(np.atleast_1d(self.times))

    def sigmas(self) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.sigma, float), (self.size(),)).copy()


def candidates_of(problem) -> list[Candidate]:
    """The fit's own series as candidates: the information of the current data."""
    out = []
    for exp in problem.experiments:
        for sid, s in exp.series.items():
            along_x = s.coordinate_name == "x"
            out.append(
                Candidate(
                    exp.name,
                    s.observable,
                    (float(s.time),) if along_x else tuple(np.asarray(s.coordinate, float)),
                    tuple(np.asarray(s.sigma, float)),
                    tuple(np.asarray(s.coordinate, float)) if along_x else s.at,
                    label=f"{exp.name}:{sid}",
                )
            )
    return out


DEFAULT_SIGMA = {
    "water_depth": 1e-3,
    "pillar_force_x": 1e-2,
    "end_wall_force_x": 1e-2,
    "deposit_height": 1e-3,
    "surface_velocity": 2e-2,
    "captured_volume": 1e-6,
}
"""The instrument sigma of each default lab measurement (:func:`default_candidates`), in the
observable's units: a depth gauge 1 mm, a load cell 0.01 N, a laser scan of the deposit 1 mm,
PIV 0.02 m/s, a sieved and weighed size class 1 mL."""


def _size_classes(diameters) -> list[tuple]:
    """[d_min, d_max) classes [m] of the gravel ``diameters``: one per size (edges halfway
    between sizes) for at most three sizes, else the diameter's terciles."""
    sizes = np.unique(np.round(np.asarray(diameters, float), 9))
    if len(sizes) <= 3:
        inner = list(0.5 * (sizes[1:] + sizes[:-1]))
    else:
        inner = list(np.quantile(diameters, [1 / 3, 2 / 3]))
    edges = [0.0, *inner, 2.0 * float(sizes[-1])]
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def default_candidates(problem) -> list[Candidate]:
    """The lab measurements :command:`jdem design` tries when no candidates are given, per
    experiment, those its scene can give, every output frame up to its fitted horizon, with the
    sigma of :data:`DEFAULT_SIGMA`: the water depth at gauges at 1/4, 1/2 and 3/4 of the flume
    (of the stretch upstream of the dam line, where there is one), the x force on the dam (on
    the downstream end wall where the flume has one and no dam), the
    surface velocity at the middle gauge, the deposit profile upstream of the dam at the
    horizon (on the scene's deposit bins), and the captured volume of each gravel size class
    (:func:`_size_classes`)."""
    out = []
    for exp in problem.experiments:
        scene = exp.scene
        times = tuple(np.arange(1, exp.n_frames + 1) * exp.frame_dt)
        dam_x = observe.dam_line(scene)
        span = float(dam_x if dam_x is not None else scene.config["domain"]["length"])
        water = bool(scene.system.n_water)
        gravel = np.asarray(scene.kind) == GRAVEL
        wanted = []
        if water:
            wanted += [("water_depth", times, f * span) for f in (0.25, 0.5, 0.75)]
            wanted.append(("surface_velocity", times, 0.5 * span))
        if scene.system.pillars:
            wanted.append(("pillar_force_x", times, None))
        elif water and observe.end_wall(scene) is not None:
            wanted.append(("end_wall_force_x", times, None))
        if gravel.any():
            edges = observe.deposit_edges(scene)
            x = 0.5 * (edges[1:] + edges[:-1])
            x = x[x < span]
            if len(x) >= 2:
                wanted.append(("deposit_height", (exp.n_frames * exp.frame_dt,), tuple(x)))
            if dam_x is not None:
                d = 2.0 * np.asarray(scene.state.particles.radius)[gravel]
                wanted += [("captured_volume", times, c) for c in _size_classes(d)]
        for observable, t, place in wanted:
            sigma = DEFAULT_SIGMA[observable]
            out.append(Candidate(exp.name, observable, t, sigma, place))
    own = {c.name for c in candidates_of(problem)}
    return [c for c in out if c.name not in own]  # what the fit measures already is not added


CANDIDATE_KEYS = ("experiment", "observable", "times", "sigma", "place", "at", "label")
"""The keys of one ``[[candidate]]`` table of a candidates file (docs/FIT.md)."""


def _grid(where, value):
    """Numbers from a number, a list or a ``{start, stop, every}`` table (stop included)."""
    if isinstance(value, dict):
        extra = sorted(set(value) - {"start", "stop", "every"})
        if extra or len(value) != 3:
            raise ValueError(f"{where} = {value!r}: expected {{start, stop, every}}")
        start, stop, every = (value[k] for k in ("start", "stop", "every"))
        numbers = [start, stop, every]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in numbers):
            raise ValueError(f"{where} = {value!r}: start, stop and every are numbers")
        if not (every > 0 and stop >= start):
            raise ValueError(f"{where} = {value!r}: needs every > 0 and stop >= start")
        n = int(math.floor((stop - start) / every + 1e-9)) + 1
        return tuple(float(v) for v in start + every * np.arange(n))
    items = value if isinstance(value, list) else [value]
    if not items or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in items):
        raise ValueError(f"{where} = {value!r}: expected a number, a list of numbers or a table")
    return tuple(float(v) for v in items) if isinstance(value, list) else float(value)


def parse_candidates(text: str) -> list[Candidate]:
    """The candidates of a candidates file's TOML ``text``: a list of ``[[candidate]]`` tables
    (keys :data:`CANDIDATE_KEYS`; ``at`` is another name of ``place``). ValueError naming
    ``candidate[i].key`` and its value."""
    import tomllib

    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"candidates file is not valid TOML: {err}") from None
    extra = sorted(set(raw) - {"candidate"})
    tables = raw.get("candidate")
    if extra or not isinstance(tables, list) or not tables:
        raise ValueError(
            f"candidates file: expected [[candidate]] tables only (found {sorted(raw)})"
        )
    out = []
    for i, t in enumerate(tables):
        where = f"candidate[{i}]"
        unknown = sorted(set(t) - set(CANDIDATE_KEYS))
        if unknown:
            raise ValueError(
                f"{where}.{unknown[0]}: unknown key; known: {', '.join(CANDIDATE_KEYS)}"
            )
        if "place" in t and "at" in t:
            raise ValueError(f"{where}: give place or at (the same key), not both")
        missing = [k for k in ("experiment", "observable", "times", "sigma") if k not in t]
        if missing:
            raise ValueError(f"{where}.{missing[0]}: missing")
        for key in ("experiment", "observable", "label"):
            if key in t and not isinstance(t[key], str):
                raise ValueError(f"{where}.{key} = {t[key]!r}: expected a string")
        place = t.get("place", t.get("at"))
        key = "place" if "place" in t else "at"
        try:
            out.append(
                Candidate(
                    t["experiment"],
                    t["observable"],
                    _grid(f"{where}.times", t["times"]),
                    _grid(f"{where}.sigma", t["sigma"]),
                    None if place is None else _grid(f"{where}.{key}", place),
                    t.get("label", ""),
                )
            )
        except ValueError as err:
            said = str(err)
            raise ValueError(said if said.startswith(where) else f"{where}: {said}") from None
    names = [c.name for c in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"candidates {twice} are given twice; give each a label of its own")
    return out


def _profile_fn(scene, width, cand: Candidate):
    """frame -> {profile: value} of the candidate at its place (one place: a (1,) profile)."""
    if cand.profile == "deposit_height":
        edges = deposit_edges_at(np.atleast_1d(cand.place))
        return observe.make_profiles_fn(scene, width, ["deposit_height"], edges=edges)
    at = None
    if cand.profile == "captured_volume":
        at = {cand.profile: np.asarray(cand.place, float).reshape(1, 2)}
    elif cand.profile in observe.LOCATED:
        at = {cand.profile: np.asarray([float(cand.place)])}
    return observe.make_profiles_fn(scene, width, [cand.profile], at=at)


def _same(a: Candidate, b: Candidate) -> bool:
    """Whether candidates ``a`` and ``b`` are one measurement (experiment, observable, place,
    times and sigmas)."""
    return (
        (a.experiment, a.observable, a.place) == (b.experiment, b.observable, b.place)
        and np.array_equal(np.atleast_1d(a.times), np.atleast_1d(b.times))
        and np.array_equal(a.sigmas(), b.sigmas())
    )


def check(problem, cands) -> None:
    """ValueError naming the first candidate that ``problem`` cannot measure: one named as a
    series of the fit's own, an unknown experiment, a profile its scene does not give (or a bad
    place), a series sampled more finely than the scene's output frames. Nothing is
    compiled."""
    by_exp = {e.name: e for e in problem.experiments}
    own = {c.name: c for c in candidates_of(problem)}
    for c in cands:
        if c.name in own and not _same(c, own[c.name]):
            raise ValueError(
                f"candidate {c.name!r}: the fit's own series has this name; give the candidate "
                "another label"
            )
        exp = by_exp.get(c.experiment)
        if exp is None:
            raise ValueError(
                f"candidate {c.name!r}: experiment = {c.experiment!r}: the fit has no such "
                f"experiment (it has: {', '.join(by_exp)})"
            )
        try:
            _profile_fn(exp.scene, exp.width, c)
        except ValueError as err:
            raise ValueError(f"candidate {c.name!r}: {err}") from None
        if OBSERVABLES[c.observable].coordinate_name == "time":
            why = observe.sampling_problem(c.name, c.times, exp.frame_dt, exp.scene.dt)
            if why:
                raise ValueError(f"candidate {c.name!r}: {why}")


def _member_prediction(exp, cands, n_frames):
    """(state, theta) -> ([series (T_c,) per candidate], overflowed) of one member."""
    fns = [_profile_fn(exp.scene, exp.width, c) for c in cands]
    comps = [OBSERVABLES[c.observable].component for c in cands]

    def record(state, params=None):
        return [fn(state)[c.profile] for fn, c in zip(fns, cands, strict=True)]

    rollout = make_rollout(exp.system, n_frames, record=record, axis_name=ENSEMBLE_AXIS)
    frame_times = jnp.arange(n_frames + 1) * exp.frame_dt

    def predict(state, theta):
        params = exp.space.to_params(theta, exp.base_params)
        final, rec = rollout(state, params)
        start = record(state)
        out = []
        for c, comp, r0, r in zip(cands, comps, start, rec, strict=True):
            series = jnp.concatenate([r0[None], r])  # (F + 1, ...)
            at = jnp.asarray(np.atleast_1d(c.times), frame_times.dtype)
            if OBSERVABLES[c.observable].coordinate_name == "x":
                out.append(
                    jax.vmap(lambda col, at=at: jnp.interp(at, frame_times, col)[0], 1)(series)
                )
                continue
            col = series if series.ndim == 1 else series[:, 0 if comp is None else comp]
            out.append(jnp.interp(at, frame_times, col))
        return out, neighbors.overflowed(final.nbrs)

    return predict


def member_series(problem, theta, cands, step=0.3):
    """Per candidate: z (1 + 2P, K, T), each packing's series at ``theta`` and at ``theta`` +-
    ``step`` along each axis of theta (the runs of the fit's ensemble uncertainty), and the cost
    in forward-run equivalents. Every candidate of an experiment is recorded by the same runs."""
    theta = np.asarray(theta, float)
    p = len(theta)
    by_exp = {e.name: e for e in problem.experiments}
    check(problem, cands)
    problem.evaluate(theta[None])  # sizes the contact lists at theta
    out, seconds = {}, 0.0
    for name, exp in by_exp.items():
        mine = [c for c in cands if c.experiment == name]
        if not mine:
            continue
        t_last = max(float(np.max(c.times)) for c in mine)
        n_frames = max(1, math.ceil(t_last / exp.frame_dt - 1e-9))
        predict = over_members(_member_prediction(exp, mine, n_frames), (0, None), ENSEMBLE_AXIS)
        dtype = exp.base_params.dt.dtype
        forward = jax.jit(predict).lower(exp.states, jnp.asarray(theta, dtype)).compile()
        t0 = time.perf_counter()
        shifts = [np.zeros(p)] + [sign * step * np.eye(p)[q] for sign in (1, -1) for q in range(p)]
        runs = [forward(exp.states, jnp.asarray(theta + d, dtype)) for d in shifts]
        jax.block_until_ready(runs)
        seconds += time.perf_counter() - t0
        if any(bool(np.any(r[1])) for r in runs):
            raise RuntimeError(f"experiment {name!r}: a contact list overflowed near theta")
        for i, c in enumerate(mine):
            out[c.name] = np.stack([np.asarray(r[0][i], float) for r in runs])
    unit = problem.unit_seconds
    return out, (seconds / unit if unit else float("nan"))


def weighted(z, sigma, fit_members: int) -> np.ndarray:
    """The residuals (1 + 2P, K, T) a fit would compare for the member series ``z`` of one
    series with instrument ``sigma`` (T,): the deviation from the packings' mean at theta,
    divided by the fit's residual weight sqrt(sigma^2 + (1 + 1/K_fit) s^2), s^2 the packings'
    variance at theta (:func:`jdem.calibrate.uncertainty.weigh_by_packing_spread`)."""
    spread = z[0].var(0, ddof=1) if z.shape[1] > 1 else np.zeros(z.shape[2])
    scale = np.sqrt(np.asarray(sigma, float) ** 2 + (1.0 + 1.0 / fit_members) * spread)
    return (z - z[0].mean(0)) / scale


def assess(blocks, space, theta, fit_members: int, step: float, groups=JACKKNIFE_GROUPS):
    """The ensemble uncertainty (:func:`jdem.calibrate.uncertainty.from_member_residuals`) that
    a fit of the series ``blocks`` (residuals (1 + 2P, K, T) each, :func:`weighted`) would
    report at ``theta``, with its jackknife over the packings (``groups`` 0: none)."""
    z = np.concatenate(list(blocks), axis=2)
    return from_member_residuals(z, space, theta, fit_members, 0.0, step, groups=groups)


def _identified(u) -> np.ndarray:
    return np.array([u.identified(i) for i in range(len(u.names))])


def smallest_set(current, candidates, measure) -> dict:
    """The smallest added set of ``candidates`` (greedy, then pruned; see the module doc).

    ``current``, ``candidates``: {name: residual block} (``current`` may be empty);
    ``measure(blocks)``: the :class:`~jdem.calibrate.uncertainty.Uncertainty` of a list of
    blocks (:func:`assess`). Returns chosen (names in the order added), identified_before /
    identified_after (P,) bools, information_after and its standard error (P,): each
    coefficient's information with the chosen set, the others profiled out, and unreachable:
    the coefficients that the greedy search does not identify with any set (adding every
    candidate can identify less than a few of them do: each series brings its noise too)."""
    cache = {}

    def info(names):
        key = tuple(names)
        if key not in cache:
            blocks = list(current.values()) + [candidates[n] for n in names]
            cache[key] = measure(blocks) if blocks else None
        return cache[key]

    def score(names):  # identified coefficients, then identified directions, then information
        u = info(names)
        if u is None:
            return 0, 0, -np.inf
        seen = sum(d["status"] == IDENTIFIED_LABEL for d in u.directions())
        logs = np.log(np.maximum(u.eigenvalues, 1e-300))
        return int(_identified(u).sum()), seen, float(np.sum(logs))

    size = (next(iter({**current, **candidates}.values())).shape[0] - 1) // 2  # P
    chosen, best = [], score([])
    while best[0] < size:  # greedy; a series that adds more noise than slope scores lower
        options = [(score(chosen + [n]), n) for n in candidates if n not in chosen]
        if not options:
            break
        top, name = max(options)
        if top <= best:
            break
        chosen.append(name)
        best = top
    for name in list(chosen):  # a later choice may make an earlier one unnecessary
        rest = [n for n in chosen if n != name]
        if score(rest)[:2] >= best[:2]:
            chosen = rest
    before, after = info([]), info(chosen)
    found = _identified(after) if after is not None else np.zeros(size, bool)
    return {
        "chosen": chosen,
        "identified_before": _identified(before) if before is not None else np.zeros(size, bool),
        "identified_after": found,
        "information_after": None if after is None else after.coefficient_information,
        "information_after_se": None if after is None else after.coefficient_information_se,
        "directions_after": None if after is None else after.directions(),
        "unreachable": ~found,
    }


def design(problem, theta, candidates, step=0.3, fit_members=None) -> dict:
    """The design report for ``problem`` (its packings: those the design runs, at least 3) at
    ``theta`` and the list ``candidates``, for a fit on ``fit_members`` packings (default the
    problem's).

    Returns a JSON-ready dict: per candidate its information about each coefficient alone
    (others known, and profiled); the current data's information, its standard error, what it
    identifies and its directions; the smallest added set, or why there is none, and the
    information with it; the cost in forward-run equivalents. ``step``: the central-difference
    step in theta (the fit's ``uncertainty_step`` of the ensemble uncertainty)."""
    space = problem.space
    names = list(space.names)
    theta = np.asarray(theta, float)
    members = min(e.members for e in problem.experiments)
    if members < 3:
        raise ValueError(f"the design runs {members} packings: it needs at least 3")
    k_fit = fit_members or members
    own = candidates_of(problem)
    runs, cost = member_series(problem, theta, own + list(candidates), step)

    def block(c):
        return weighted(runs[c.name], c.sigmas(), k_fit)

    def measure(blocks, groups=JACKKNIFE_GROUPS):
        return assess(blocks, space, theta, k_fit, step, groups)

    def per_coefficient(values):
        return dict(zip(names, map(float, values), strict=True))

    current = {c.name: block(c) for c in own}
    added = {c.name: block(c) for c in candidates}
    table = {}
    for name, b in added.items():
        u = measure([b], groups=0)
        table[name] = {
            "information": per_coefficient(np.diag(u.information)),
            "profiled": per_coefficient(u.coefficient_information),
            "directions": measure([b]).directions(),  # the measurement alone
        }
    result = smallest_set(current, added, measure)
    every = measure(list(current.values()) + list(added.values()))
    unreachable = [n for n, u in zip(names, result["unreachable"], strict=True) if u]
    box = space.psi(np.full(space.size, 50.0)) - space.psi(np.full(space.size, -50.0))
    info_after, se_after = result["information_after"], result["information_after_se"]
    half = quantile_95(members - 1)  # the t quantile of the ensemble on these packings
    statement = (
        (
            "every coefficient is identified with the chosen set"
            if result["chosen"]
            else "the current data identify every coefficient: nothing needs adding"
        )
        if not unreachable
        else "none of the candidates identifies "
        + ", ".join(
            f"{n} (its information with the best set {info_after[i]:.3g}"
            + ("" if se_after is None else f" +- {se_after[i]:.2g}")
            + f": 95 % interval {2 * half / math.sqrt(max(info_after[i], 1e-300)):.3g}"
            f" in log against a box of {box[i]:.3g})"
            for i, n in enumerate(names)
            if result["unreachable"][i]
        )
    )
    now = measure(list(current.values()))
    return {
        "coefficients": names,
        "packings": members,
        "fit_members": k_fit,
        "step": step,
        "candidates": table,
        "current": {
            "information": per_coefficient(np.diag(now.information)),
            "profiled": per_coefficient(now.coefficient_information),
            "profiled_se": None
            if now.coefficient_information_se is None
            else per_coefficient(now.coefficient_information_se),
            "identified": dict(zip(names, map(bool, _identified(now)), strict=True)),
            "directions": now.directions(),
        },
        "chosen": result["chosen"],
        "identified_after": dict(zip(names, map(bool, result["identified_after"]), strict=True)),
        "information_after": per_coefficient(result["information_after"]),
        "information_after_se": None if se_after is None else per_coefficient(se_after),
        "directions_after": result["directions_after"],
        "directions_with_every_candidate": every.directions(),
        "statement": statement,
        "quantile_95": half,  # every 95 % interval: +- this x sigma (Student-t, packings - 1)
        "quantile_dof": members - 1,
        "noise": "the ensemble uncertainty a fit reports (docs/CALIBRATION.md): the packings' "
        "realisations propagated through the fit (a sandwich over P x P matrices), residuals "
        "weighted by sqrt(sigma^2 + (1 + 1/K) s^2)",
        "cost_forward_runs": cost,
    }


def table(report) -> str:
    """The design report as text: each candidate's information per coefficient, the current
    data's identified and flat directions, the smallest added set (or why there is none), the
    cost."""
    names = report["coefficients"]
    rows = {"(current data)": report["current"]["information"]}
    rows.update({k: v["information"] for k, v in report["candidates"].items()})
    width = max(len(k) for k in rows) + 2
    head = "".join(f"{n:>16}" for n in names)
    lines = [
        "expected information about each ln(coefficient), the others known (1 / variance):",
        f"{'candidate':<{width}}{head}",
    ]
    lines += [f"{k:<{width}}" + "".join(f"{v[n]:16.3g}" for n in names) for k, v in rows.items()]
    known = [n for n, ok in report["current"]["identified"].items() if ok]
    unknown = [n for n in names if n not in known]
    lines.append(
        "current data identify: "
        + (", ".join(known) or "none")
        + "; not identified by these data: "
        + (", ".join(unknown) or "none")
    )
    for d in report["current"]["directions"]:
        lines.append(f"  {_direction_line(d)}")
    for name, c in report["candidates"].items():
        for d in c["directions"]:
            if d["status"] == IDENTIFIED_LABEL:
                lines.append(f"  {name} alone identifies {_direction_line(d)}")
    for d in report["directions_with_every_candidate"]:
        lines.append(f"  with every candidate: {_direction_line(d)}")
    if report["chosen"] or unknown:
        lines.append("smallest added set: " + ("; ".join(report["chosen"]) or "none"))
    lines.append(report["statement"])
    lines.append(f"cost: {report['cost_forward_runs']:.1f} forward-run equivalents")
    return "\n".join(lines)


def _direction_line(d) -> str:
    """One direction of a report as text: its combination, information +- its standard error
    and status."""
    combo = " ".join(f"{c:+.2f} {n}" for n, c in d["combination"].items())
    se = d["information_se"]
    pm = "" if se is None else f" +- {se:.2g}"
    return f"direction {combo}: information {d['information']:.3g}{pm} ({d['status']})"


def figure(report, png) -> None:
    """Bar chart of each candidate's information per coefficient (log scale) into ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = report["coefficients"]
    rows = {"(current data)": report["current"]["information"]}
    rows.update({k: v["information"] for k, v in report["candidates"].items()})
    values = np.array([[row[n] for n in names] for row in rows.values()])
    positive = values[values > 0]
    floor = positive.min() / 10 if len(positive) else 1e-12
    x = np.arange(len(rows))
    bar = 0.8 / len(names)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(rows) * len(names) + 2), 4.5))
    for j, n in enumerate(names):
        ax.bar(x + (j - (len(names) - 1) / 2) * bar, np.maximum(values[:, j], floor), bar, label=n)
    ax.set_yscale("log")
    ax.set_xticks(x, list(rows), rotation=30, ha="right", fontsize=8)
    ax.set_xlabel("measurement (each alone)")
    ax.set_ylabel("information about ln(coefficient) [-]")
    chosen = ", ".join(report["chosen"]) or "none"
    ax.set_title(
        "expected information (1 / variance of ln value, the others known)\n"
        f"smallest added set: {chosen}",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
