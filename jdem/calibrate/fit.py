"""Running a fit: ``jdem calibrate FIT.toml -o fit.h5 [--resume]``.

:func:`build_problem` turns a :class:`~jdem.calibrate.spec.FitSpec` into a
:class:`~jdem.calibrate.problem.Problem`: for each experiment the measured data (made
dimensional with the experiment's ``scale`` symbols), its member packings, and **one dt for the
whole fit**, the smallest ``dt = "auto"`` over every corner of the parameter box (s_E, eta_w and
the stiffnesses move the stable step; a fixed dt keeps the loss a smooth function of theta and
every candidate stable). :func:`run_fit` runs the chosen optimiser, appends every iteration to
the fit file (flushed: an interrupted fit loses nothing and ``--resume`` continues from the last
iteration), then estimates the uncertainty (:mod:`jdem.calibrate.uncertainty`), stores the
measured and fitted profiles with the ensemble band, and writes ``fit.json`` (the fitted values
under their dotted names with sigma, the loss and the cost) and ``fit.png``.

Fit file layout (HDF5)::

  /            attrs: format = "jdem-fit", jdem_version, title, spec (TOML text), names (JSON),
                      dt (JSON {experiment: dt}), dt_corner (JSON), unit_seconds, status,
                      inputs (JSON {input: sha256}: the spec text, each data file, each scene
                      text), costs (JSON: the measured cost units), wall_seconds,
                      weights_list_widths, list_widths (JSON {experiment: {list: widths}}:
                      the contact-list widths the residual weights were computed at, and
                      those after the last iteration), profile_width (JSON: the profiles'
                      smoothing length [m], null: exact)
  history/     iteration, theta (I,P), values (I,P), loss, cost, runs, failed (one row per
               iteration); optimiser-specific columns (accepted, lam, mean, sigma, ...)
  state/       the optimiser's resumable state after the last iteration: plain numbers and
               arrays (CMA-ES: the seed, every generation's candidates and the values told),
               attrs sha256 (a digest of them all)
  result/      theta, values, sigma_log, sigma_log_data, covariance_log, eigenvalues,
               eigenvectors, chi2, member_values;
               ensemble uncertainty: chi2_fresh, uncertainty_step, member_residuals
               (1 + 2P, M, R): each fresh member's residuals at the fit, then at +step and
               -step in each coefficient (``--report`` reuses them at the same theta and step)
  uncertainty_progress/  theta, uncertainty_step, member_residuals: the packings run so far,
               written after every :data:`UNCERTAINTY_CHUNK` of them (an interrupted
               uncertainty continues from them)
  profiles/<experiment>/<series>/  coordinate, measured, sigma, start, fitted, band_low,
               band_high (member min / max at the fit), start_band_low/high

Numeric datasets carry Fletcher-32 checksums. ``--resume`` and ``--report`` first read every
object back, check the state's digest and that it matches the last history row, and compare
the input fingerprints and the spec with the current ones; any difference is refused before
anything is compiled. No file is unpickled or evaluated: the state is numbers, replayed.

**Why a fit file keeps its list widths.** A run's result in float32 depends on its compiled
program, and the program on the contact lists' widths: XLA fuses and rounds the rollout
differently at another width (one step, jitted alone, gives the same bits at every width; the
rollout's program does not). Under chaos the rounding then grows (a lattice-packed collapse:
velocities 7e-9 m/s apart after one frame, 0.6 m/s after 20), so one doubling of the lists
moved the a = 1 collapse's loss from 36.0 to 39.0 at the same coefficients. The lists widen
when a run overflows and stay wide in that process, so the loss at a point depends on the
widths in force. ``--resume``, ``--report`` and ``--evaluate --fit-file`` first weigh at the
widths the fit weighed at, then widen to those of its last iteration
(:func:`weigh_as_the_fit`): they run the programs the fit ran, and a resumed fit continues as
the uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import tomllib
from pathlib import Path

import h5py
import jax
import numpy as np

from jdem import interrupts, outputs
from jdem._version import __version__
from jdem.calibrate import estimators, optimizers, trust, uncertainty
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.problem import Problem
from jdem.calibrate.space import SpaceError
from jdem.calibrate.spec import FitError, resume_differences
from jdem.data import DataError, read_measured
from jdem.params import SCENE_KEYS, ParamPathError, get_leaf
from jdem.scene import load_scene, read_scene_text

FORMAT = "jdem-fit"


PROGRESS = "uncertainty_progress"
UNCERTAINTY_CHUNK = 4
"""Fresh packings run per batch by the ensemble uncertainty: smaller batches rebuild less often
(every member's lists are rebuilt when any one needs it) and an interrupt loses at most one."""
FIGURE_EVERY = 30.0
"""Wall seconds between two drawings of the fit figure while the fit runs."""
SMOOTH_WIDTH = 1e-3
"""The profiles' smoothing length [m] where a derivative is taken through them
(:func:`profile_width`)."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def scene_fingerprint(text: str, names) -> str:
    """sha256 of a scene file's settings less the fitted coefficients ``names`` (dotted): a
    fit sets those in every run, so their values in the file, like its comments and layout,
    cannot change any of its runs."""
    config = tomllib.loads(text)
    for key in scene_overrides(dict.fromkeys(names, 0.0)):
        *tables, leaf = key.split(".")
        table = config
        for name in tables:
            table = table.get(name) if isinstance(table, dict) else None
        if isinstance(table, dict):
            table.pop(leaf, None)
    return _sha256(json.dumps(config, sort_keys=True, default=str).encode())


def input_fingerprints(spec) -> dict:
    """{input: sha256} of everything a fit reads: its spec text, and per experiment the data
    file's bytes and the scene file's settings (:func:`scene_fingerprint`): a resumed fit must
    see the same inputs."""
    out = {"fit specification": _sha256(spec.text.encode())}
    for i, e in enumerate(spec.experiments):
        where = f"experiments[{i}]"
        try:
            out[f"{where}.data"] = _sha256(Path(e.data).read_bytes())
        except OSError as err:
            raise FitError(f"{where}.data = {e.data!r}: {err.strerror or err}") from err
        _, text = read_scene_text(e.scene)
        out[f"{where}.scene"] = scene_fingerprint(text, spec.space.names)
    return out


def changed_inputs(spec, stored: dict) -> list[str]:
    """The inputs of ``spec`` whose fingerprint differs from the ``stored`` one (the fit
    specification left out: :func:`resume_differences` compares its settings). A scene
    fingerprinted by its text, as older jdem did, still matches while that text is unchanged."""
    current = input_fingerprints(spec)
    changed = []
    for key in sorted(stored.keys() | current.keys()):
        if key == "fit specification" or stored.get(key) == current.get(key):
            continue
        if key.endswith(".scene") and key in stored:
            if stored[key] == _sha256(read_scene_text(_input_file(spec, key))[1].encode()):
                continue
        changed.append(_input_path(spec, key))
    return changed


def _input_file(spec, key: str):
    """The file behind an :func:`input_fingerprints` key (``experiments[0].data``), or None."""
    head, _, field = key.partition(".")
    if not head.startswith("experiments["):
        return None
    return getattr(spec.experiments[int(head[len("experiments[") : -1])], field)


def _input_path(spec, key: str) -> str:
    """An :func:`input_fingerprints` key with its file: ``experiments[0].data (run1.h5)``."""
    where = _input_file(spec, key)
    return key if where is None else f"{key} ({where})"


def state_digest(state: dict) -> str:
    """sha256 of an optimiser state (keys, dtypes, shapes and bytes, in key order)."""
    h = hashlib.sha256()
    for key in sorted(state):
        a = np.ascontiguousarray(np.asarray(state[key]))
        h.update(f"{key}:{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def scene_overrides(values: dict) -> dict:
    """Scene-file keys of dotted coefficient values (``mu_roll`` is ``rolling_friction``)."""
    out = {}
    for name, v in values.items():
        parts = name.split(".")
        parts[-1] = SCENE_KEYS.get(parts[-1], parts[-1])
        out[".".join(parts)] = float(v)
    return out


def fit_dt(scene, overrides: dict, space, names=None) -> tuple[float, dict]:
    """The smallest ``dt = "auto"`` of ``scene`` (with ``overrides``) over the box's corners,
    and that corner; ``names``: the fitted coefficients the scene has (default all)."""
    best = (math.inf, {})
    for corner in space.corners():
        corner = {k: v for k, v in corner.items() if names is None or k in names}
        over = {**overrides, **scene_overrides(corner), "dt": "auto"}
        dt = load_scene(scene, over).dt
        if dt < best[0]:
            best = (dt, corner)
    return best


def _series(exp_spec) -> tuple[dict, object]:
    try:
        data = read_measured(exp_spec.data)
    except DataError as err:
        raise FitError(f"experiment {exp_spec.name!r}: {err}") from err
    wanted = exp_spec.series or tuple(data.series)
    missing = [s for s in wanted if s not in data.series]
    if missing:
        raise FitError(
            f"experiment {exp_spec.name!r}: series {missing} not in {exp_spec.data} "
            f"(it has: {', '.join(data.series)})"
        )
    out = {}
    for sid in wanted:
        s = data.series[sid]
        if s.dimensionless:
            try:
                s = s.dimensional(**exp_spec.scale)
            except DataError as err:
                raise FitError(f"experiments.{exp_spec.name}.scale: {err}") from err
        out[sid] = s
    return out, data


def check_names(experiments, space) -> list[tuple[str, ...]]:
    """The fitted names each experiment's scene has. The scenes of a joint fit need not share
    every coefficient (a water-only dam break has no gravel friction; its runs ignore it), but
    each coefficient must be one of some experiment's scene (FitError naming it if not)."""
    have, missing = [], {}
    for e in experiments:
        params = load_scene(e.scene, e.overrides).params
        names = []
        for name in space.names:
            try:
                get_leaf(params, name)
                names.append(name)
            except ParamPathError as err:
                missing.setdefault(name, (e.name, err))
        have.append(tuple(names))
    for name in space.names:
        if not any(name in names for names in have):
            where, err = missing[name]
            raise FitError(f"parameters.{name}: no experiment's scene has it ({where!r}: {err})")
    return have


def fitted_horizon(exp_spec):
    """The last fitted time [s]: ``horizon``, and a ``set.duration`` ends it too (a run of
    that duration cannot predict later data)."""
    times = [exp_spec.horizon, exp_spec.overrides.get("duration")]
    times = [t for t in times if t is not None]
    return min(times) if times else None


def profile_width(method: dict, derivative: bool = False):
    """The smoothing length [m] of the profiles a fit compares (None: exact): the method's
    ``width`` where it is set; else exact profiles for a method that takes no derivative
    through them (the smoothed estimator, CMA-ES), so that the fit compares the measured
    quantity itself, and :data:`SMOOTH_WIDTH` for one that does (forward, reverse, hybrid, and
    auto until :func:`resolve_method` has chosen) or where ``derivative`` asks for it (the trust
    check's tangents). A smooth profile lies off the exact one: the highest top's smooth form lies
    below the highest top by about the spread of the tops within a width of it (0.5 mm on a
    collapsed column), many sigma of a precise height."""
    if method["width"] is not None:
        return method["width"]
    zeroth = method["estimator"] == "smoothed" or method["optimizer"] == "cma-es"
    return None if zeroth and not derivative else SMOOTH_WIDTH


def stored_width(method: dict, stored: dict):
    """The profiles' smoothing length [m] (None: exact) a stored fit ran on, from its file's
    root attributes ``stored``: ``profile_width``; a file from before it was stored ran on the
    method's ``width`` or, unset, :data:`SMOOTH_WIDTH`."""
    if "profile_width" in stored:
        return json.loads(stored["profile_width"])
    return method["width"] if method["width"] is not None else SMOOTH_WIDTH


def resolve_method(problem, theta0, spec, log=print, stored=None):
    """(choice, spec): the method as the fit runs it (:func:`jdem.calibrate.trust.resolve_method`
    at ``theta0``) and the spec with it, ``problem``'s profiles set to its
    :func:`profile_width` (an ``auto`` estimator that chose the smoothed one compares exact
    profiles from now on), or, for a stored fit (its file's attributes ``stored``), to those it
    ran on (:func:`stored_width`)."""
    choice = trust.resolve_method(problem, theta0, spec.method, log)
    if stored:
        width = stored_width(spec.method, stored)
    else:
        width = profile_width({**choice.method, "width": spec.method["width"]})
    problem.set_width(width)
    return choice, dataclasses.replace(spec, method={**choice.method, "width": width})


def build_problem(spec, log=print, members=None, first=0, width=...):
    """(Problem, details) for a FitSpec; details: dt per experiment, its corner, the data.

    ``members`` packings per experiment (default the method's), starting at packing ``first``
    (the ensemble uncertainty uses packings the fit did not); ``width``: the profiles'
    smoothing length [m] (None: exact; default :func:`profile_width` of the method)."""
    members = members or spec.method["members"]
    width = profile_width(spec.method) if width is ... else width
    space = spec.space
    experiments, details = [], {"dt": {}, "dt_corner": {}, "data": {}, "names": {}}
    for e, names in zip(spec.experiments, check_names(spec.experiments, space), strict=True):
        details["names"][e.name] = names
        series, data = _series(e)
        horizon = fitted_horizon(e)
        dt, corner = fit_dt(e.scene, e.overrides, space, names)
        details["dt"][e.name], details["dt_corner"][e.name] = dt, corner
        details["data"][e.name] = data
        start = scene_overrides({c.name: c.start for c in space.coefficients if c.name in names})
        over = {**e.overrides, **start, "dt": dt}
        scenes = member_scenes(e.scene, over, members, first)
        where = f" from packing {first}" if first else ""
        log(
            f"jdem: experiment {e.name!r}: {scenes[0].system.n} particles x "
            f"{members} packings{where}, dt = {dt:.4g} s (stiffest corner: "
            f"{', '.join(f'{k}={v:g}' for k, v in corner.items())})"
        )
        experiments.append(
            Experiment(e.name, scenes, series, space, width, e.weight, horizon, e.offset)
        )
    return Problem(experiments, space), details


def make_estimator(method, size: int):
    kind = method["estimator"]
    if kind == "smoothed":
        return estimators.Smoothed(
            method["sigma"], method["pairs"] or size, method["seed"], method["smoothed_trials"]
        )
    if kind == "hybrid":
        return estimators.Hybrid(
            method["window"],
            method["sigma"],
            method["pairs"] or size,
            method["seed"],
            method["bias_threshold"],
        )
    return estimators.ESTIMATORS[kind](method["window"])


def make_optimizer(method, size: int):
    name, extra = method["optimizer"], {}
    if method["max_iterations"]:
        extra["max_iterations"] = method["max_iterations"]
    if name == "cma-es":
        return optimizers.CMAES(method["sigma0"], method["popsize"], method["seed"], **extra)
    est = make_estimator(method, size)
    if name == "adam":
        return optimizers.Adam(est, method["learning_rate"], **extra)
    return optimizers.LevenbergMarquardt(
        est, trials_by_estimator=method["smoothed_trials"], broyden=method["broyden"], **extra
    )


def _column(value):
    return np.asarray(value if not isinstance(value, str) else value.encode())


def _checksummed(value) -> dict:
    """Fletcher-32 for numeric arrays (HDF5 filters need chunked, non-empty data)."""
    value = np.asarray(value)
    return {"fletcher32": value.dtype.kind in "biuf" and value.ndim > 0 and value.size > 0}


class FitFile:
    """Append-only fit file: every iteration flushed (see the module doc)."""

    def __init__(self, path, spec, details, problem, resume=False):
        self.path = Path(path)
        self.file = outputs.H5File(self.path, resume=resume)  # locked, atomic, flushed
        if not resume:
            self.file.attrs.update(
                format=FORMAT,
                jdem_version=__version__,
                title=spec.title,
                spec=spec.text,
                names=json.dumps(list(spec.space.names)),
                dt=json.dumps(details["dt"]),
                dt_corner=json.dumps(details["dt_corner"]),
                inputs=json.dumps(details["inputs"]),
                weights_list_widths=json.dumps(details["weights_list_widths"]),
                profile_width=json.dumps(details["profile_width"]),
                wall_seconds=0.0,
                status="running",
            )
            self.file.create_group("history")
        self.file.attrs["list_widths"] = json.dumps(problem.list_widths())
        self.file.attrs["unit_seconds"] = problem.unit_seconds
        self.file.attrs["costs"] = json.dumps(problem.cost_units())
        self.file.flush()

    def history(self) -> dict:
        return {k: self.file["history"][k][()] for k in self.file["history"]}

    def state(self):
        if "state" not in self.file:
            return None
        g = self.file["state"]
        return {k: (g[k][()] if g[k].shape else g[k][()].item()) for k in g}

    def append(self, record: dict, problem, wall_seconds: float):
        h = self.file["history"]
        for key, value in record.items():
            if key == "state":
                continue
            value = _column(value)
            if key not in h:
                numeric = value.dtype.kind in "biuf"
                h.create_dataset(
                    key,
                    shape=(0,) + value.shape,
                    maxshape=(None,) + value.shape,
                    dtype=value.dtype if numeric else h5py.string_dtype(),
                    chunks=(16,) + value.shape if numeric else None,
                    fletcher32=numeric,
                )
            ds = h[key]
            ds.resize(ds.shape[0] + 1, axis=0)
            ds[-1] = value
        if "state" in self.file:
            del self.file["state"]
        g = self.file.create_group("state")
        state = {key: np.asarray(value) for key, value in record["state"].items()}
        for key, value in state.items():
            g.create_dataset(key, data=value, **_checksummed(value))
        g.attrs["sha256"] = state_digest(state)
        self.file.attrs["costs"] = json.dumps(problem.cost_units())
        self.file.attrs["list_widths"] = json.dumps(problem.list_widths())
        self.file.attrs["wall_seconds"] = wall_seconds
        self.file.flush()

    def write_group(self, name, data: dict):
        if name in self.file:
            del self.file[name]
        g = self.file.create_group(name)
        for key, value in data.items():
            items = value.items() if isinstance(value, dict) else [(None, value)]
            for sub, arr in items:
                arr = np.bytes_(arr.encode()) if isinstance(arr, str) else np.asarray(arr)
                path = key if sub is None else f"{key}/{sub}"
                g.create_dataset(path, data=arr, **_checksummed(arr))
        self.file.flush()

    def member_residuals(self, theta, step):
        """The most ensemble member residuals stored at exactly this ``theta`` and ``step``
        (the result's, or an interrupted uncertainty's progress), or None."""
        found = None
        for name in ("result", PROGRESS):
            g = self.file.get(name)
            if g is None or "member_residuals" not in g or "uncertainty_step" not in g:
                continue
            same = (
                np.array_equal(g["theta"][()], theta) and float(g["uncertainty_step"][()]) == step
            )
            if same and (found is None or g["member_residuals"].shape[1] > found.shape[1]):
                found = g["member_residuals"][()]
        return found

    def save_member_residuals(self, theta, step, z):
        """Flush the member residuals ``z`` run so far at ``theta`` and ``step``."""
        self.write_group(
            PROGRESS, {"theta": theta, "uncertainty_step": step, "member_residuals": z}
        )

    def set_status(self, status):
        self.file.attrs["status"] = status
        self.file.flush()

    def close(self):
        self.file.close()


def profiles_at(problem, theta, theta0, at_fit=None) -> dict:
    """Measured and simulated series (ensemble mean and member band) at the fit and start;
    ``at_fit``: the fit's packings' :class:`~jdem.calibrate.problem.Evaluation` at ``theta``
    if already run."""
    if at_fit is None:
        at_fit = problem.evaluate(theta[None])
    at_start = problem.evaluate(theta0[None])
    out = {}
    for exp, at, at0 in zip(problem.experiments, at_fit.members, at_start.members, strict=True):
        for sid, s in exp.series.items():
            cut = exp.target.slices[sid]
            fit, start = at[0][:, cut], at0[0][:, cut]
            out[f"{exp.name}/{sid}"] = {
                "coordinate": s.coordinate,
                "measured": s.value,
                "sigma": s.sigma,
                "fitted": fit.mean(0),
                "band_low": fit.min(0),
                "band_high": fit.max(0),
                "start": start.mean(0),
                "start_band_low": start.min(0),
                "start_band_high": start.max(0),
                "observable": s.observable,
                "units": s.units,
                "coordinate_units": s.coordinate_units,
            }
    return out


def run_fit(spec, out, resume=False, log=print, report_only=False, max_time=None) -> dict:
    """Run the fit ``spec`` to its budget, writing ``out`` (HDF5), ``.json`` and ``.png``.

    Returns the results dict that is written to JSON. Ctrl-C / SIGTERM are deferred to the end
    of the current iteration (:mod:`jdem.interrupts`): the fit file is then marked interrupted
    and ``resume=True`` continues from it. ``report_only``: do not optimise; recompute the
    uncertainty, profiles, JSON and figure at the last stored iteration of ``out``.
    ``max_time``: wall seconds the fit may take, earlier sessions of a resumed fit included (no
    iteration starts after it), beside the method's budget of forward-run equivalents.
    """
    if max_time is not None and not (isinstance(max_time, int | float) and max_time > 0):
        raise FitError(f"--max-time = {max_time!r}: expected a positive number of seconds")
    with interrupts.deferred() as stop:
        stop.at("the set-up: loading the scenes, one compile and one timed forward run")
        return _run_fit(spec, out, resume or report_only, log, stop, report_only, max_time)


def check_resume(spec, out, report_only=False, how=None) -> dict:
    """Refuse, before anything is compiled, to resume ``out`` with another specification or
    other inputs, or when it is damaged (checksums, the state's digest); returns its root
    attributes. ``how``: the option named in the refusals (default --resume or --report)."""
    how = how or ("--report" if report_only else "--resume")
    try:
        with h5py.File(out, "r") as f:
            attrs = dict(f.attrs)
            damaged = _damage(f)
            state = set(f["state"]) if "state" in f else set()
    except OSError as err:
        raise FitError(f"{how} {out}: not a readable fit file ({err})") from err
    fmt, stored = attrs.get("format"), attrs.get("spec")
    if fmt != FORMAT or stored is None:
        raise FitError(f"{how} {out}: not a jdem fit file (format {fmt!r}, expected {FORMAT!r})")
    if damaged:
        raise FitError(
            f"{how} {out}: the fit file is damaged: {damaged}; it cannot be trusted: start "
            "a new fit file with -o"
        )
    changed = resume_differences(stored, spec.text)
    if changed:
        raise FitError(
            f"{how} {out}: the fit specification differs from the one the file was started "
            f"with ({'; '.join(changed)}); only the title, method.budget, "
            "method.max_iterations and the method.uncertainty settings may change on resume: "
            "start a new fit file with -o"
        )
    cma = spec.method["optimizer"] == "cma-es"
    if not report_only and cma and state and "candidates" not in state:
        raise FitError(f"{how} {out}: {optimizers.NOT_REPLAYABLE}")
    if "inputs" not in attrs:
        raise FitError(
            f"{how} {out}: the file holds no fingerprints of its inputs (written by an older "
            "jdem), so a changed data or scene file would go unnoticed: start a new fit file"
        )
    changed = changed_inputs(spec, json.loads(attrs["inputs"]))
    if changed:
        raise FitError(
            f"{how} {out}: {', '.join(changed)} changed since the fit was "
            "started (its content hash differs): the stored iterations belong to other inputs; "
            "start a new fit file with -o"
        )
    return attrs


def weigh_as_the_fit(problem, theta0, stored: dict) -> tuple[dict, dict]:
    """The residual weights at ``theta0`` (:func:`uncertainty.weigh_by_packing_spread`) and
    the list widths they were computed at, on the lists of the fit whose fit file's root
    attributes are ``stored`` (empty for a new fit): first at the widths that fit weighed at,
    then widened to those of its last iteration (the module doc says why)."""
    if "weights_list_widths" in stored:
        problem.set_list_widths(json.loads(stored["weights_list_widths"]))
    at = problem.list_widths()
    weights = uncertainty.weigh_by_packing_spread(problem, theta0)
    if "list_widths" in stored:
        problem.set_list_widths(json.loads(stored["list_widths"]))
    return weights, at


def _damage(f) -> str:
    """What in an open fit file cannot be trusted ("" if nothing): an object that cannot be
    read back (a checksum fails), a state whose digest or cost does not match."""
    bad = []

    def visit(name, obj):
        if not bad and isinstance(obj, h5py.Dataset):
            try:
                obj[()]
            except (OSError, RuntimeError, ValueError, TypeError) as err:
                bad.append(f"{name} cannot be read back ({err})")

    f.visititems(visit)
    if bad or "state" not in f:
        return bad[0] if bad else ""
    g = f["state"]
    state = {k: np.asarray(g[k][()]) for k in g}
    if g.attrs.get("sha256") != state_digest(state):
        return "state/ does not match its sha256 digest (altered after it was written)"
    cost = f["history/cost"][()] if "history" in f and "cost" in f["history"] else []
    if not len(cost) or float(cost[-1]) != float(state.get("cost", np.nan)):
        return "state/cost does not match the last history row"
    return ""


def _duration(seconds: float) -> str:
    seconds = max(0.0, float(seconds))
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class Progress:
    """Progress lines of a fit: the clock time, the elapsed wall time and the time left,
    estimated from this session's seconds per forward-run equivalent (capped by the wall-time
    budget)."""

    def __init__(self, log, budget: optimizers.Budget, cost: float):
        self.log, self.budget, self.cost = log, budget, cost
        self.session_cost, self.t0 = 0.0, time.perf_counter()

    def left(self) -> float | None:
        if self.session_cost <= 0:
            return None
        rate = (time.perf_counter() - self.t0) / self.session_cost
        left = max(0.0, self.budget.cost - self.cost) * rate
        if self.budget.seconds is not None:
            left = min(left, max(0.0, self.budget.seconds - self.budget.elapsed()))
        return left

    def stamp(self) -> str:
        left = self.left()
        tail = "" if left is None else f", about {_duration(left)} left"
        return f"[{time.strftime('%H:%M:%S')}, {_duration(self.budget.elapsed())} elapsed{tail}]"

    def evaluated(self, what: str, seconds: float, cost: float):
        """One evaluation of the problem is done (Problem.progress)."""
        if np.isfinite(cost):
            self.cost, self.session_cost = self.cost + cost, self.session_cost + cost
        self.log(f"jdem: {self.stamp()} {what} in {seconds:.3g} s")

    def recorded(self, cost: float):
        """An iteration is stored, with the cost the optimiser counted."""
        self.cost = cost


def plan_line(spec, problem, details, budget) -> str:
    """What the fit will cost, before it starts: the unit, the dt the bounds force, the budget
    in minutes, and the uncertainty's member runs."""
    unit, method, p = problem.unit_seconds, spec.method, spec.space.size
    dts = ", ".join(f"{k}: {v:.4g} s" for k, v in details["dt"].items())
    line = (
        f"jdem: plan: one forward run (all experiments, one packing) takes {unit:.3g} s "
        f"(compile {problem.compile_seconds:.1f} s); dt forced by the bounds: {dts}; the budget "
        f"of {budget.cost:g} forward-run equivalents is about {_duration(budget.cost * unit)}"
    )
    if budget.seconds is not None:
        line += f", capped by --max-time at {_duration(budget.seconds)}"
    if method["uncertainty"] == "ensemble":
        runs = method["uncertainty_members"] * (1 + 2 * p)
        line += (
            f"; then the ensemble uncertainty, {runs} member runs (about {_duration(runs * unit)})"
        )
    return line


def set_up(spec, stored: dict, log=print, out=None):
    """The problem of the fit ``spec`` as it runs, new (``stored`` empty) or continued from the
    root attributes ``stored`` of its fit file ``out`` (its cost unit, profiles and list
    widths): (problem,
    details, the spec with the method resolved, the method's choice, the residual weights)."""
    problem, details = build_problem(spec, log)
    details["inputs"] = input_fingerprints(spec)
    theta0 = spec.space.theta0
    if "costs" in stored:  # the unit the stored costs were counted in: no timing run
        problem.restore_cost_units(json.loads(stored["costs"]))
        log(f"jdem: one forward run costs {problem.unit_seconds:.3g} s (stored in {out})")
    else:
        problem.measure_unit(theta0)
    choice, spec = resolve_method(problem, theta0, spec, log, stored)
    details["profile_width"] = spec.method["width"]
    weights, details["weights_list_widths"] = weigh_as_the_fit(problem, theta0, stored)
    return problem, details, spec, choice, weights


def reopen(spec, out, log=print):
    """A complete or stopped fit file ``out`` of ``spec`` set up as ``--report`` sets it up
    (:func:`check_resume`, :func:`set_up`): (problem, the resolved spec)."""
    problem, _, spec, _, _ = set_up(spec, check_resume(spec, out, report_only=True), log, out)
    return problem, spec


def _run_fit(spec, out, resume, log, stop, report_only, max_time) -> dict:
    stored = check_resume(spec, out, report_only) if resume else {}
    problem, details, spec, choice, weights = set_up(spec, stored, log, out)
    theta0 = spec.space.theta0
    budget = optimizers.Budget(
        spec.method["budget"], max_time, float(stored.get("wall_seconds", 0.0))
    )
    opt = make_optimizer(spec.method, spec.space.size)
    if "costs" not in stored:
        log(plan_line(spec, problem, details, budget))
    stop.check()
    fit_file = FitFile(out, spec, details, problem, resume=resume)
    stop.at(
        "the current iteration (for CMA-ES its whole generation) or chunk of uncertainty "
        "packings is written, which can take as long as one iteration"
    )
    status = stored.get("status", "running")
    state = fit_file.state() if resume else None
    if resume and state is None:
        if report_only:
            fit_file.close()
            raise FitError(f"--report: {out} holds no iteration yet")
        log("jdem: no iteration stored yet; starting the fit from the beginning")
    names = spec.space.names
    progress = Progress(log, budget, float(state["cost"]) if state else 0.0)
    png = Path(out).with_suffix(".png")
    drawn = [-math.inf]

    def record(rec):
        fit_file.append(rec, problem, budget.elapsed())
        progress.recorded(rec["cost"])
        vals = ", ".join(f"{n}={v:.4g}" for n, v in zip(names, rec["values"], strict=True))
        note = f" [{rec['failed']}]" if rec.get("failed") else ""
        best = "best candidate's " if "mean" in rec and rec["iteration"] else ""
        log(
            f"jdem: {progress.stamp()} {opt.name} iteration {rec['iteration']}: {best}loss "
            f"{rec['loss']:.5g} at {vals}; cost {rec['cost']:.1f} of {budget.cost:g} forward "
            f"runs{note}"
        )
        if time.perf_counter() - drawn[0] >= FIGURE_EVERY:
            _figure(fit_file, spec, png, None)
            drawn[0] = time.perf_counter()
        stop.check()  # a safe point: this iteration is on disk

    try:
        if report_only:
            theta = optimizers.fitted_theta(fit_file.history())
        else:
            problem.progress = progress.evaluated
            try:
                theta = opt.run(problem, theta0, budget, record, state)
            except optimizers.ReplayError as err:
                raise FitError(f"--resume {out}: {err}") from err
            finally:
                problem.progress = None
            if not budget.left(0.0):
                log(f"jdem: the wall-time budget (--max-time {max_time:g} s) is spent")
        step = spec.method["uncertainty_step"]
        residuals = fit_file.member_residuals(theta, step)

        def save(z):
            fit_file.save_member_residuals(theta, step, z)
            stop.check()  # a safe point: these packings are on disk

        at_fit = problem.evaluate(theta[None])
        try:
            unc = estimate_uncertainty(spec, problem, theta, log, residuals, save, at_fit)
        except RuntimeError as err:  # a run at theta +- step blew up
            raise FitError(
                f"the uncertainty at the fit: {err}; the iterations are stored in {out}: try "
                f"a smaller method.uncertainty_step (now {step:g}) with --report"
            ) from err
        final, polished = theta, None
        if spec.method["polish"]:
            final, unc, at_fit, polished = polish(problem, theta, unc, at_fit, step, log)
        fit_file.write_group(
            "result",
            {
                "theta": theta,  # where the uncertainty's packings ran
                "final_theta": final,  # the fit: theta, or its Gauss-Newton polish
                "values": unc.values,
                "sigma_log": unc.sigma_psi,
                "sigma_log_data": unc.sigma_psi_data,
                "covariance_log": unc.covariance,
                "eigenvalues": unc.eigenvalues,
                "eigenvectors": unc.eigenvectors,
                "member_values": unc.member_values,
                "chi2": unc.chi2,
                **(
                    {}
                    if unc.chi2_fresh is None
                    else {
                        "chi2_fresh": unc.chi2_fresh,
                        # a report on fewer members keeps the runs of the others
                        "member_residuals": unc.member_residuals
                        if residuals is None or residuals.shape[1] <= unc.member_residuals.shape[1]
                        else residuals,
                        "uncertainty_step": spec.method["uncertainty_step"],
                    }
                ),
            },
        )
        if PROGRESS in fit_file.file:  # the result holds every packing run
            del fit_file.file[PROGRESS]
        prof = profiles_at(problem, final, theta0, at_fit)
        fit_file.write_group("profiles", prof)
        hist = fit_file.history()
        valley = valley_report(problem, final, unc, hist, spec.space)
        log(f"jdem: {valley['message']}")
        wall = budget.elapsed()
        if not report_only:
            fit_file.file.attrs["wall_seconds"] = wall
        results = results_dict(spec, details, problem, unc, hist, wall)
        results.update(
            method_choice=choice.as_dict(),
            residual_weights=weights,
            identified_at_information_se=uncertainty.Z_IDENTIFIED,
            valley=valley,
        )
        if polished is not None:
            results["polish"] = polished
        fit_file.set_status("complete")
    except KeyboardInterrupt:
        if not report_only:
            fit_file.file.attrs["wall_seconds"] = budget.elapsed()
        fit_file.set_status(
            f"interrupted; continue with {'--report' if report_only else '--resume'}"
        )
        raise
    except Exception as err:
        # a failed report leaves the fit as it was (a complete fit stays complete)
        fit_file.set_status(status if report_only else f"failed: {err}")
        raise
    finally:
        fit_file.close()
    if report_only:  # the fit's own wall time, not the report's
        results["report_wall_seconds"] = budget.elapsed() - budget.spent_seconds
        results["wall_seconds"] = budget.spent_seconds
    Path(out).with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
    _figure(None, spec, png, (prof, hist, results))
    return results


def _figure(fit_file, spec, png, final):
    """Draw the fit figure: while the fit runs, its history so far (``fit_file``); at the end,
    ``final`` = (profiles, history, results)."""
    from jdem.calibrate.figures import fit_figure

    if final is None:
        fit_figure({}, fit_file.history(), spec.space, png)
        return
    prof, hist, results = final
    intervals = {n: p["interval_95"] for n, p in results["parameters"].items()}
    fit_figure(prof, hist, spec.space, png, truth=results.get("truth"), intervals=intervals)


def estimate_uncertainty(spec, problem, theta, log=print, stored=None, save=None, at_fit=None):
    """The uncertainty at the fit ``theta`` by the method's ``uncertainty`` choice.

    Ensemble: ``stored`` member residuals (1 + 2P, M0, R) at this theta and step (a fit file's,
    on ``--report``) are reused: the first ``uncertainty_members`` of them, and runs only for
    the packings beyond M0, :data:`UNCERTAINTY_CHUNK` at a time, each chunk's residuals joined
    to the stored ones and passed to ``save`` (if given) before the next chunk runs; ``at_fit``:
    the fit's packings' evaluation at ``theta`` if already run."""
    method = spec.method
    step, k = method["uncertainty_step"], method["members"]
    if method["uncertainty"] == "gauss-newton":
        return uncertainty.estimate(problem, theta, step)
    m = method["uncertainty_members"]
    kept = 0 if stored is None else min(stored.shape[1], m)
    log(
        f"jdem: ensemble uncertainty on {m} fresh packings (step {step:g} in theta)"
        + (f"; the residuals of {kept} are stored at this fit and reused" if kept else "")
    )
    if at_fit is None:
        at_fit = problem.evaluate(theta[None])
    fit_residuals = at_fit.residuals[0]
    fit_chi2 = float(np.sum(fit_residuals**2))
    z = stored[:, :kept] if kept else None
    cost, done = 0.0, kept
    while done < m:
        fresh, _ = build_problem(spec, log, min(UNCERTAINTY_CHUNK, m - done), first=k + done)
        fresh.count_in_unit_of(problem)
        uncertainty.copy_weights(fresh, problem)
        chunk, chunk_cost = uncertainty.member_residuals(fresh, theta, step, log)
        z = chunk if z is None else np.concatenate([z, chunk], 1)
        cost, done = cost + chunk_cost, z.shape[1]
        if save is not None:
            save(z)
        log(f"jdem: the residuals of {done} of {m} fresh packings are stored")
    unc = uncertainty.from_member_residuals(
        z, spec.space, theta, k, fit_chi2, step, fit_residuals=fit_residuals
    )
    unc.cost = cost
    for line in unc.unconverged():
        log(f"jdem: warning: {line}")
    return unc


POLISH_NOISE = 2.0
"""A polish is not kept if the fit's chi^2 rises by more than this many of its noise
(:func:`~jdem.calibrate.uncertainty.chi2_noise`) at the polished point."""


def polish(problem, theta, unc, at_fit, step, log=print):
    """One Gauss-Newton step with the ensemble's Jacobian where the fit has not converged
    (:meth:`~jdem.calibrate.uncertainty.Uncertainty.unconverged`): ``theta`` moved along the
    identified directions by the :func:`~jdem.calibrate.uncertainty.pooled_step` of the fit's K
    packings and the M fresh ones; the uncertainty then
    :func:`~jdem.calibrate.uncertainty.moved` there.

    Under chaos a move draws the fit's packings' realisation afresh, so their chi^2 at the new
    point is no test of the step (its noise, measured on the fresh packings, can exceed the
    decrease the step buys). The step is taken only where the fresh packings alone ask for it
    too (their step has the same sign along it), within the members' difference ``step`` in
    theta (where their Jacobian was measured), and kept unless the run fails, the fit's chi^2
    rises by more than :data:`POLISH_NOISE` times its noise, or the fit's residuals at the new
    point still ask for a step beyond sigma (the test that called the fit unconverged: one
    linear step did not reach the optimum); one evaluation, ``members`` runs of each
    experiment.

    ``at_fit``: the fit's packings' evaluation at ``theta``. Returns (theta, uncertainty, the
    evaluation at that theta, the report's ``polish`` entry)."""
    record = {"accepted": False, "cost_forward_runs": 0.0, "member_runs": 0}

    def refused(reason):
        record["reason"] = reason
        log(f"jdem: no Gauss-Newton polish: {reason}")
        return theta, unc, at_fit, record

    if unc.method != "ensemble" or not unc.unconverged():
        record["reason"] = "no identified direction along which the fit stopped short"
        return theta, unc, at_fit, record
    k = min(e.members for e in problem.experiments)
    fit_residuals = at_fit.residuals[0]
    move, fresh_move = uncertainty.pooled_step(unc, fit_residuals, k)
    names = problem.space.names
    dirs = [d for d in unc.directions() if d.get("remaining_step") is not None]
    record.update(
        step_log=dict(zip(names, map(float, move), strict=True)),
        steps_along_identified={
            "fit": [d["remaining_step"] for d in dirs],
            "fresh": [float(np.array(list(d["combination"].values())) @ fresh_move) for d in dirs],
            "pooled": [float(np.array(list(d["combination"].values())) @ move) for d in dirs],
        },
        chi2_before=unc.chi2,
    )
    steps = record["steps_along_identified"]
    if any(a * b <= 0 for a, b in zip(steps["fit"], steps["fresh"], strict=True)):
        return refused("the fresh packings do not ask for the fit's step (opposite signs)")
    psi = unc.psi + move
    values = np.where(unc.is_log, np.exp(psi), psi)
    try:
        moved_theta = problem.space.theta(values)
    except SpaceError as err:
        return refused(f"the step leaves the box ({err})")
    reach = float(np.max(np.abs(moved_theta - theta)))
    if reach > step:
        return refused(
            f"the step reaches {reach:.3g} in theta, beyond the members' difference step "
            f"{step:g}: resume the fit with a larger budget"
        )
    ev = problem.evaluate(moved_theta[None])
    chi2 = np.inf if ev.failed[0] else float(np.sum(ev.residuals[0] ** 2))
    noise = uncertainty.chi2_noise(unc, k)
    record.update(cost_forward_runs=ev.cost, member_runs=ev.runs, chi2_after=chi2, chi2_noise=noise)
    if ev.failed[0] or chi2 > unc.chi2 + POLISH_NOISE * noise:
        return refused(
            ev.failed[0]
            or f"chi^2 rises from {unc.chi2:.6g} to {chi2:.6g}, beyond {POLISH_NOISE:g} x its "
            f"noise {noise:.3g}"
        )
    out = uncertainty.moved(unc, values, chi2, ev.residuals[0])
    left = out.unconverged()
    record["unconverged_after"] = left
    if left:
        return refused(
            "at the polished point the fit's residuals still ask for a step beyond sigma "
            f"({'; '.join(left)}): one linear step does not describe this loss there"
        )
    record.update(accepted=True, reason="the fit's and the fresh packings ask for it")
    record["values"] = dict(zip(names, map(float, values), strict=True))
    log(
        f"jdem: Gauss-Newton polish kept (chi^2 {unc.chi2:.6g} -> {chi2:.6g}, its noise "
        f"{noise:.3g}): " + ", ".join(f"{n}={v:.4g}" for n, v in zip(names, values, strict=True))
    )
    return moved_theta, out, ev, record


def valley_report(problem, theta, unc, history, space) -> dict:
    """:func:`uncertainty.valley` from the fit's history and a :func:`uncertainty.scan` of the
    coefficients not identified (which also marks the one-sided ones), on the fit's packings."""
    scanned = uncertainty.scan(problem, theta, unc)
    key = "best_theta" if "best_theta" in history else "theta"  # cma-es: the loss is the best's
    chi2 = 2.0 * np.asarray(history["loss"], float)
    keep = np.isfinite(chi2)
    points = np.concatenate([np.asarray(history[key], float)[keep], scanned["theta"]])
    k = min(e.members for e in problem.experiments)
    noise = uncertainty.chi2_noise(unc, k) if unc.method == "ensemble" else None
    out = uncertainty.valley(
        unc, space, theta, unc.chi2, points, np.concatenate([chi2[keep], scanned["chi2"]]), noise
    )
    out["scan_cost_forward_runs"] = scanned["cost_forward_runs"]
    return out


def known_truth(details) -> dict:
    """The true value of each fitted coefficient whose every experiment (every one whose scene
    has it) has synthetic data made at one stated value of it. One real data set among them,
    and its true value is not known: it is left out."""
    truth = {}
    for name in {n for names in details["names"].values() for n in names}:
        values = []
        for exp, names in details["names"].items():
            data = details["data"][exp]
            if name in names:
                values.append((data.truth or {}).get(name) if data.synthetic else None)
        if None not in values and np.allclose(values, values[0]):
            truth[name] = values[0]
    return truth


def results_dict(spec, details, problem, unc, history, wall) -> dict:
    truth = known_truth(details)
    out = {
        "title": spec.title,
        "parameters": unc.as_dict(),
        "directions": unc.directions(),
        "unconverged": unc.unconverged(),
        "loss": 0.5 * unc.chi2,
        "chi2": unc.chi2,
        "reduced_chi2": unc.chi2 / unc.dof,
        "iterations": int(history["iteration"][-1]) if "iteration" in history else 0,
        "cost_forward_runs": float(history["cost"][-1]) if "cost" in history else 0.0,
        "member_runs": int(history["runs"][-1]) if "runs" in history else 0,
        "uncertainty_cost_forward_runs": unc.cost,
        "uncertainty_warning": unc.warning,
        "uncertainty_method": unc.method,
        # every 95 % interval is +- quantile_95 x sigma_log: Student-t on quantile_dof degrees
        # of freedom for the ensemble (M - 1), the normal (dof None) for Gauss-Newton
        "quantile_95": unc.quantile_95,
        "quantile_dof": unc.quantile_dof,
        "contributions": uncertainty.contributions(unc, problem),
        "unit_seconds": problem.unit_seconds,
        "wall_seconds": wall,
        "devices": [str(d) for d in jax.devices()],  # the members were spread over these
        "method": spec.method,
        "dt": details["dt"],
        "dt_corner": details["dt_corner"],
    }
    if unc.chi2_fresh is not None:
        out["ensemble_covariance"] = "sandwich"  # (results before it: a synthetic likelihood)
        out["chi2_fresh"] = unc.chi2_fresh
        out["reduced_chi2_fresh"] = unc.chi2_fresh / unc.dof
    if truth:
        out["truth"] = truth
        out["error_log"] = {
            n: float(np.log(out["parameters"][n]["value"] / truth[n])) for n in truth
        }
        out["covered_95"] = {  # identified coefficients only: the others have no interval
            n: bool(abs(out["error_log"][n]) <= unc.quantile_95 * out["parameters"][n]["sigma_log"])
            for n in truth
            if out["parameters"][n]["identified"]
        }
    return out
