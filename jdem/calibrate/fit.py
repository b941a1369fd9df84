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
                      dt (JSON {experiment: dt}), dt_corner (JSON), unit_seconds, status
  history/     iteration, theta (I,P), values (I,P), loss, cost, runs, failed (one row per
               iteration); optimiser-specific columns (accepted, lam, sigma, ...)
  state/       the optimiser's resumable state after the last iteration
  result/      theta, values, sigma_log, covariance_log, eigenvalues, chi2, member_values;
               ensemble uncertainty: chi2_fresh, uncertainty_step, member_residuals
               (1 + 2P, M, R): each fresh member's residuals at the fit, then at +step and
               -step in each coefficient (``--report`` reuses them at the same theta and step)
  uncertainty_progress/  theta, uncertainty_step, member_residuals: the packings run so far,
               written after every :data:`UNCERTAINTY_CHUNK` of them (an interrupted
               uncertainty continues from them)
  profiles/<experiment>/<series>/  coordinate, measured, sigma, start, fitted, band_low,
               band_high (member min / max at the fit), start_band_low/high
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import h5py
import jax
import numpy as np

from jdem import interrupts
from jdem._version import __version__
from jdem.calibrate import estimators, optimizers, uncertainty
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.problem import Problem
from jdem.calibrate.spec import FitError, resume_differences
from jdem.measured import DataError, read_measured
from jdem.params import SCENE_KEYS, ParamPathError, get_leaf
from jdem.scene import load_scene

FORMAT = "jdem-fit"


PROGRESS = "uncertainty_progress"
UNCERTAINTY_CHUNK = 4
"""Fresh packings run per batch by the ensemble uncertainty: smaller batches rebuild less often
(every member's lists are rebuilt when any one needs it) and an interrupt loses at most one."""


def scene_overrides(values: dict) -> dict:
    """Scene-file keys of dotted coefficient values (``mu_roll`` is ``rolling_friction``)."""
    out = {}
    for name, v in values.items():
        parts = name.split(".")
        parts[-1] = SCENE_KEYS.get(parts[-1], parts[-1])
        out[".".join(parts)] = float(v)
    return out


def fit_dt(scene, overrides: dict, space) -> tuple[float, dict]:
    """The smallest ``dt = "auto"`` of ``scene`` (with ``overrides``) over the box's corners,
    and that corner."""
    best = (math.inf, {})
    for corner in space.corners():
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


def check_names(exp_spec, space):
    """Every fitted name must be a coefficient of the experiment's scene (FitError if not)."""
    params = load_scene(exp_spec.scene, exp_spec.overrides).params
    for name in space.names:
        try:
            get_leaf(params, name)
        except ParamPathError as err:
            raise FitError(f"parameters.{name} (experiment {exp_spec.name!r}): {err}") from err


def build_problem(spec, log=print, members=None, first=0):
    """(Problem, details) for a FitSpec; details: dt per experiment, its corner, the data.

    ``members`` packings per experiment (default the method's), starting at packing ``first``
    (the ensemble uncertainty uses packings the fit did not)."""
    members = members or spec.method["members"]
    method, space = spec.method, spec.space
    experiments, details = [], {"dt": {}, "dt_corner": {}, "data": {}}
    for e in spec.experiments:
        series, data = _series(e)
        check_names(e, space)
        dt, corner = fit_dt(e.scene, e.overrides, space)
        details["dt"][e.name], details["dt_corner"][e.name] = dt, corner
        details["data"][e.name] = data
        start = scene_overrides({c.name: c.start for c in space.coefficients})
        over = {**e.overrides, **start, "dt": dt}
        scenes = member_scenes(e.scene, over, members, first)
        where = f" from packing {first}" if first else ""
        log(
            f"jdem: experiment {e.name!r}: {scenes[0].system.n} particles x "
            f"{members} packings{where}, dt = {dt:.4g} s (stiffest corner: "
            f"{', '.join(f'{k}={v:g}' for k, v in corner.items())})"
        )
        experiments.append(
            Experiment(
                e.name, scenes, series, space, method["width"], e.weight, e.horizon, e.offset
            )
        )
    return Problem(experiments, space), details


def make_estimator(method, size: int):
    kind = method["estimator"]
    if kind == "smoothed":
        return estimators.Smoothed(
            method["sigma"], method["pairs"] or size, method["seed"], method["smoothed_trials"]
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
        est, trials_by_estimator=method["smoothed_trials"], **extra
    )


class FitFile:
    """Append-only fit file: every iteration flushed (see the module doc)."""

    def __init__(self, path, spec, details, problem, resume=False):
        self.path = Path(path)
        self.file = h5py.File(self.path, "a" if resume else "w")
        if not resume:
            self.file.attrs.update(
                format=FORMAT,
                jdem_version=__version__,
                title=spec.title,
                spec=spec.text,
                names=json.dumps(list(spec.space.names)),
                dt=json.dumps(details["dt"]),
                dt_corner=json.dumps(details["dt_corner"]),
                status="running",
            )
            self.file.create_group("history")
        self.file.attrs["unit_seconds"] = problem.unit_seconds
        self.file.flush()

    def history(self) -> dict:
        return {k: self.file["history"][k][()] for k in self.file["history"]}

    def state(self):
        if "state" not in self.file:
            return None
        g = self.file["state"]
        return {k: (g[k][()] if g[k].shape else g[k][()].item()) for k in g}

    def append(self, record: dict):
        h = self.file["history"]
        for key, value in record.items():
            if key == "state":
                continue
            value = np.asarray(value if not isinstance(value, str) else value.encode())
            if key not in h:
                dtype = h5py.string_dtype() if value.dtype.kind in "SU" else value.dtype
                h.create_dataset(
                    key, shape=(0,) + value.shape, maxshape=(None,) + value.shape, dtype=dtype
                )
            ds = h[key]
            ds.resize(ds.shape[0] + 1, axis=0)
            ds[-1] = value
        if "state" in self.file:
            del self.file["state"]
        g = self.file.create_group("state")
        for key, value in record["state"].items():
            g.create_dataset(key, data=np.asarray(value))
        self.file.flush()

    def write_group(self, name, data: dict):
        if name in self.file:
            del self.file[name]
        g = self.file.create_group(name)
        for key, value in data.items():
            if isinstance(value, dict):
                for sub, arr in value.items():
                    g.create_dataset(f"{key}/{sub}", data=np.asarray(arr))
            else:
                g.create_dataset(key, data=np.asarray(value))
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


def profiles_at(problem, theta, theta0) -> dict:
    """Measured and simulated series (ensemble mean and member band) at the fit and start."""
    ev = problem.evaluate(np.stack([theta, theta0]))
    out = {}
    for exp, members in zip(problem.experiments, ev.members, strict=True):
        for sid, s in exp.series.items():
            cut = exp.target.slices[sid]
            fit, start = members[0][:, cut], members[1][:, cut]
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
            }
    return out


def run_fit(spec, out, resume=False, log=print, report_only=False) -> dict:
    """Run the fit ``spec`` to its budget, writing ``out`` (HDF5), ``.json`` and ``.png``.

    Returns the results dict that is written to JSON. Ctrl-C / SIGTERM are deferred to the end
    of the current iteration (:mod:`jdem.interrupts`): the fit file is then marked interrupted
    and ``resume=True`` continues from it. ``report_only``: do not optimise; recompute the
    uncertainty, profiles, JSON and figure at the last stored iteration of ``out``.
    """
    with interrupts.deferred() as stop:
        return _run_fit(spec, out, resume or report_only, log, stop, report_only)


def check_resume(spec, out):
    """Refuse, before anything is compiled, to resume ``out`` with another specification."""
    try:
        with h5py.File(out, "r") as f:
            fmt, stored = f.attrs.get("format"), f.attrs.get("spec")
    except OSError as err:
        raise FitError(f"--resume {out}: not a readable fit file ({err})") from err
    if fmt != FORMAT or stored is None:
        raise FitError(f"--resume {out}: not a jdem fit file (format {fmt!r}, expected {FORMAT!r})")
    changed = resume_differences(stored, spec.text)
    if changed:
        raise FitError(
            f"--resume {out}: the fit specification differs from the one the file was started "
            f"with ({'; '.join(changed)}); only the title, method.budget, "
            "method.max_iterations and the method.uncertainty settings may change on resume: "
            "start a new fit file with -o"
        )


def _run_fit(spec, out, resume, log, stop, report_only) -> dict:
    if resume:
        check_resume(spec, out)
    problem, details = build_problem(spec, log)
    opt = make_optimizer(spec.method, spec.space.size)
    theta0 = spec.space.theta0
    t0 = time.perf_counter()
    unit = problem.measure_unit(theta0)
    log(
        f"jdem: one forward run (all experiments, one packing) takes {unit:.3g} s; "
        f"compile {problem.compile_seconds:.1f} s"
    )
    stop.check()
    fit_file = FitFile(out, spec, details, problem, resume=resume)
    state = fit_file.state() if resume else None
    if resume and state is None:
        if report_only:
            fit_file.close()
            raise FitError(f"--report: {out} holds no iteration yet")
        log("jdem: no iteration stored yet; starting the fit from the beginning")
    names = spec.space.names

    def record(rec):
        fit_file.append(rec)
        vals = ", ".join(f"{n}={v:.4g}" for n, v in zip(names, rec["values"], strict=True))
        note = f" [{rec['failed']}]" if rec.get("failed") else ""
        log(
            f"jdem: {opt.name} iteration {rec['iteration']}: loss {rec['loss']:.5g}, {vals}; "
            f"cost {rec['cost']:.1f} forward runs{note}"
        )
        stop.check()  # a safe point: this iteration is on disk

    try:
        if report_only:
            theta = np.asarray(fit_file.history()["theta"][-1], float)
        else:
            theta = opt.run(problem, theta0, spec.method["budget"], record, state)
        step = spec.method["uncertainty_step"]
        stored = fit_file.member_residuals(theta, step)

        def save(z):
            fit_file.save_member_residuals(theta, step, z)
            stop.check()  # a safe point: these packings are on disk

        unc = estimate_uncertainty(spec, problem, theta, log, stored, save)
        fit_file.write_group(
            "result",
            {
                "theta": theta,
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
                        if stored is None or stored.shape[1] <= unc.member_residuals.shape[1]
                        else stored,
                        "uncertainty_step": spec.method["uncertainty_step"],
                    }
                ),
            },
        )
        if PROGRESS in fit_file.file:  # the result holds every packing run
            del fit_file.file[PROGRESS]
        prof = profiles_at(problem, theta, theta0)
        fit_file.write_group("profiles", prof)
        hist = fit_file.history()
        results = results_dict(spec, details, problem, unc, hist, time.perf_counter() - t0)
        fit_file.set_status("complete")
    except KeyboardInterrupt:
        fit_file.set_status(
            f"interrupted; continue with {'--report' if report_only else '--resume'}"
        )
        raise
    except Exception as err:
        fit_file.set_status(f"failed: {err}")
        raise
    finally:
        fit_file.close()
    json_path = Path(out).with_suffix(".json")
    if report_only and json_path.is_file():  # the fit's own wall time, not the report's
        results["report_wall_seconds"] = results["wall_seconds"]
        results["wall_seconds"] = json.loads(json_path.read_text()).get("wall_seconds")
    json_path.write_text(json.dumps(results, indent=1) + "\n")
    from jdem.calibrate.figures import fit_figure

    fit_figure(prof, hist, names, Path(out).with_suffix(".png"), truth=results.get("truth"))
    return results


def estimate_uncertainty(spec, problem, theta, log=print, stored=None, save=None):
    """The uncertainty at the fit ``theta`` by the method's ``uncertainty`` choice.

    Ensemble: ``stored`` member residuals (1 + 2P, M0, R) at this theta and step (a fit file's,
    on ``--report``) are reused: the first ``uncertainty_members`` of them, and runs only for
    the packings beyond M0, :data:`UNCERTAINTY_CHUNK` at a time, each chunk's residuals joined
    to the stored ones and passed to ``save`` (if given) before the next chunk runs."""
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
    fit_chi2 = float(np.sum(problem.evaluate(theta[None]).residuals[0] ** 2))
    z = stored[:, :kept] if kept else None
    cost, done = 0.0, kept
    while done < m:
        fresh, _ = build_problem(spec, log, min(UNCERTAINTY_CHUNK, m - done), first=k + done)
        fresh.count_in_unit_of(problem)
        chunk, chunk_cost = uncertainty.member_residuals(fresh, theta, step, log)
        z = chunk if z is None else np.concatenate([z, chunk], 1)
        cost, done = cost + chunk_cost, z.shape[1]
        if save is not None:
            save(z)
        log(f"jdem: the residuals of {done} of {m} fresh packings are stored")
    unc = uncertainty.from_member_residuals(z, spec.space, theta, k, fit_chi2, step)
    unc.cost = cost
    return unc


def results_dict(spec, details, problem, unc, history, wall) -> dict:
    truth = {}
    for data in details["data"].values():
        if data.synthetic and data.truth:
            truth.update({k: v for k, v in data.truth.items() if k in spec.space.names})
    out = {
        "title": spec.title,
        "parameters": unc.as_dict(),
        "directions": unc.directions(),
        "loss": 0.5 * unc.chi2,
        "chi2": unc.chi2,
        "reduced_chi2": unc.chi2 / unc.dof,
        "iterations": int(history["iteration"][-1]) if "iteration" in history else 0,
        "cost_forward_runs": float(history["cost"][-1]) if "cost" in history else 0.0,
        "member_runs": int(history["runs"][-1]) if "runs" in history else 0,
        "uncertainty_cost_forward_runs": unc.cost,
        "uncertainty_warning": unc.warning,
        "uncertainty_method": unc.method,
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
        out["covered_95"] = {
            n: bool(abs(out["error_log"][n]) <= 1.96 * out["parameters"][n]["sigma_log"])
            for n in truth
        }
    return out
