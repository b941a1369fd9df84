"""The joint fit against its peers at equal member-run budgets: GrainLearning, CMA-ES, jdem's
gradient path, on one fit file.

    python benchmarks/peers.py FIT.toml --truth TRUTH.json --budget 120 \\
        [--methods grainlearning,cma-es,lm-smoothed,lm-auto] [--gl-iterations 4] [--work DIR]
    python benchmarks/peers.py --setup      # only make the GrainLearning environment

Every method spends about ``--budget`` member runs (one rollout of one packing of one
experiment) on the same fit file: the same data, packings, dt, residual weights and box.

- ``grainlearning``: GrainLearning's iterative Bayesian filter (SMC with the Gaussian-mixture
  resampling, as its YADE IO examples run it: ``IODynamicSystem`` + ``IterativeBayesianFilter``),
  in a virtual environment of its own (``benchmarks/.peers-env``, made on the first run with
  ``pip install grainlearning==2.0.5``: it needs numpy < 2, JAX numpy >= 2). Its driver script,
  written into the work folder, runs there and evaluates each iteration's samples with
  ``jdem calibrate FIT.toml --evaluate`` (files and the command line, as it drives YADE). It
  samples ln(value) of each log coefficient (the value of a linear one) in the fit's box, and
  its observations are the fit's weighted residuals r: it compares o + r with o (o_i = 1 + i / R,
  i < R, a series with a range for its error printout) with ``scale_cov_with_max``, so its
  covariance sigma max(o)^2 I is a multiple of the identity and its likelihood
  exp(-L / (sigma max(o)^2)), L the fit's loss, sigma tuned by GrainLearning to its target
  effective sample size. It uses no start point.
  Its estimate after each iteration is the posterior mean, its uncertainty the posterior
  standard deviation (covered: the mean within 1.96 of them of the truth).
- ``cma-es``: ``jdem calibrate`` with ``optimizer = "cma-es"`` (its estimate: the distribution
  mean).
- ``lm-ESTIMATOR``: ``jdem calibrate`` with Levenberg-Marquardt on that estimator
  (``lm-smoothed``, ``lm-auto``: the trust check's choice, ``lm-forward``, ``lm-hybrid``);
  with the suffix ``-broyden`` (``lm-smoothed-broyden``), Broyden updates of the Jacobian
  between estimates (``method.broyden``).
- ``--reuse METHOD=FIT.h5``: a jdem method's fit that a study has run already (the reduced joint
  twin's, calibration/studies/joint_twin.py, is ``lm-smoothed`` at 344 member runs): read
  after checking that it is that method's fit of this fit file at this budget (settings, data
  and scene fingerprints, stopped by its budget).

The fits keep the fit file's other settings (members, uncertainty, seed, ...) and get
``budget`` = member runs / experiments forward-run equivalents (a forward run of every
experiment on one packing is one), so a forward-only method spends the member-run budget and a
derivative run costs what it costs (its member runs are fewer); an optimiser stops at the first
iteration past its budget. Their uncertainty (the fit's 95 % intervals, identified coefficients
only) is estimated after the budget, at its own cost (``uncertainty_cost_forward_runs``).

Per method the results file holds the curve (member runs, forward-run equivalents, the
values and |log(value / truth)| per coefficient after every iteration), the final values and
errors, and whether the uncertainty covers the truth; its ``summary.directions`` the same
along every direction a jdem fit identifies (the signed error w . ln(value / truth), the
member runs to CMA-ES's final error along it), drawn in a figure beside the results file
(``.png``). ``summary.loss`` is the fit's loss at the truth and at every method's final values
on the fit's own packings; ``summary.loss_fresh`` the same on the fit's ``uncertainty_members``
fresh packings (``jdem calibrate --evaluate --fresh``), and at each final point moved along each
identified direction onto the truth's coordinate: where the moved point's fresh loss is the
lower, the data ask for the truth along that direction and the method stopped short of it;
where it is the higher, the method's error along it is what the data prefer. Each method's
run is kept in the work folder (default ``benchmarks/results/peers/FIT``) as it finishes
(``METHOD.json``; a jdem method's fit file ``METHOD.fit.h5`` with ``jdem calibrate``'s
``METHOD.fit.json``); a re-run skips the methods done with the same settings and resumes an
interrupted fit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import numpy as np
from common import RESULTS, command, machine, out_argument, positive, write_results

ENV = Path(__file__).resolve().parent / ".peers-env"
GRAINLEARNING = "grainlearning==2.0.5"
METHODS = ("grainlearning", "cma-es", "lm-smoothed", "lm-auto")
ESTIMATORS = ("smoothed", "auto", "forward", "hybrid")
BROYDEN = "-broyden"
"""The suffix of a Levenberg-Marquardt method with Broyden updates between estimates
(``lm-smoothed-broyden``)."""
INSIDE = 1e-6
"""GrainLearning's box is the fit's shrunk by this share of its width at each end: its Halton
sequence starts at the lower corner, which the fit's open box excludes."""


def obs_max(residuals: int) -> float:
    """The largest observation o_i = 1 + i / R the driver gives GrainLearning (i < R)."""
    return 1.0 + (residuals - 1) / residuals


FAILED_RESIDUAL = 1e3
"""The residual GrainLearning is given for a sample whose run failed (likelihood ~ 0)."""

DRIVER = r'''"""GrainLearning's iterative Bayesian filter with jdem as its model (written by
benchmarks/peers.py; runs in the GrainLearning environment). Usage: python driver.py config.json
"""
import csv
import json
import math
import os
import subprocess
import sys

import numpy as np
from grainlearning import BayesianCalibration
from grainlearning.dynamic_systems import IODynamicSystem

cfg = json.load(open(sys.argv[1]))
names, logs = cfg["names"], cfg["log"]
gl_names = [("ln_" if log else "") + n for n, log in zip(names, logs)]
obs = 1.0 + np.arange(cfg["residuals"]) / cfg["residuals"]  # one per residual, in [1, 2)
with open("obs.txt", "w") as f:
    f.write("# step r\n" + "".join(f"{i} {v!r}\n" for i, v in enumerate(obs)))


def run_jdem(calibration):
    system = calibration.system
    it, psi = system.curr_iter, system.param_data
    values = np.where(logs, np.exp(psi), psi)
    points, table = f"points_iter{it}.csv", f"evaluated_iter{it}.csv"
    with open(points, "w", newline="") as f:
        csv.writer(f).writerows([names] + [[repr(float(v)) for v in row] for row in values])
    env = {**os.environ, "PYTHONPATH": cfg["pythonpath"]}
    cmd = cfg["jdem"] + ["calibrate", cfg["fit"], "--evaluate", points, "-o", table]
    with open(f"jdem_iter{it}.log", "w") as log:
        subprocess.run(cmd, check=True, env=env, stdout=log, stderr=subprocess.STDOUT)
    rows = list(csv.DictReader(open(table)))
    mag = math.floor(math.log(len(rows), 10)) + 1
    for j, row in enumerate(rows):
        r = np.array([float(v) for k, v in row.items() if k.startswith("residual:")])
        if row["failed"] or not np.all(np.isfinite(r)):
            r = np.full(cfg["residuals"], cfg["failed_residual"])
        stem = f"{system.sim_name}_Iter{it}_Sample{str(j).zfill(mag)}"
        with open(f"{stem}_sim.txt", "w") as f:
            lines = [f"{i} {o + v!r}\n" for i, (o, v) in enumerate(zip(obs, r))]
            f.write("# step r\n" + "".join(lines))
        with open(f"{stem}_param.txt", "w") as f:
            f.write("# " + " ".join(gl_names) + "\n" + " ".join(repr(float(p)) for p in psi[j]))
        record["losses"].setdefault(it, []).append(float(row["loss"]))


calibration = BayesianCalibration.from_dict(
    {
        "num_iter": cfg["iterations"],
        "callback": run_jdem,
        "system": {
            "system_type": IODynamicSystem,
            "param_min": cfg["lower"],
            "param_max": cfg["upper"],
            "param_names": gl_names,
            "num_samples": cfg["samples"],
            "obs_data_file": "obs.txt",
            "obs_names": ["r"],
            "ctrl_name": "step",
            "sim_name": "jdem",
            "sim_data_dir": "sim_data",
            "sim_data_file_ext": ".txt",
        },
        "inference": {
            "Bayes_filter": {"ess_target": cfg["ess_target"], "scale_cov_with_max": True},
            "sampling": {
                "max_num_components": cfg["components"],
                "covariance_type": "full",
                "n_init": 1,
                "random_state": cfg["seed"],
            },
        },
        "save_fig": -1,
    }
)
record = {"iterations": [], "losses": {}}
calibration.system.backup_sim_data()
for _ in range(cfg["iterations"]):
    it = calibration.curr_iter
    stopped = calibration.run_one_iteration()
    system, posterior = calibration.system, calibration.inference.posterior
    record["iterations"].append(
        {
            "iteration": it,
            "samples": system.param_data.tolist(),
            "loss": record["losses"][it],
            "posterior": posterior.tolist(),
            "sigma": float(np.ravel(system.sigma_max)[0]),
        }
    )
    if stopped:
        break
del record["losses"]
json.dump(record, open("result.json", "w"), indent=1)
'''


def env_python(env: Path = ENV, make: bool = True) -> tuple[Path, str]:
    """The GrainLearning environment's interpreter and GrainLearning's version; the environment
    is made (a venv, ``pip install``) when it is missing and ``make``. SystemExit if it cannot
    be had."""
    python = env / "bin" / "python"
    probe = [str(python), "-c", "import importlib.metadata as m; print(m.version('grainlearning'))"]
    found = subprocess.run(probe, capture_output=True, text=True) if python.is_file() else None
    if found is not None and found.returncode == 0:
        return python, found.stdout.strip()
    if not make:
        raise SystemExit(f"no GrainLearning environment at {env}")
    print(f"making the GrainLearning environment {env} ({GRAINLEARNING})", flush=True)
    subprocess.run([sys.executable, "-m", "venv", "--clear", str(env)], check=True)
    pip = [str(python), "-m", "pip", "install", "--quiet", GRAINLEARNING]
    if subprocess.run(pip).returncode != 0:
        raise SystemExit(f"pip install {GRAINLEARNING} failed (offline?); no GrainLearning run")
    return env_python(env, make=False)


def _jdem_root() -> str:
    import jdem

    return str(Path(jdem.__file__).resolve().parents[1])


def _jdem_env() -> dict:
    """The environment of a jdem subprocess: this checkout's jdem first."""
    path = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": _jdem_root() + (os.pathsep + path if path else "")}


def run_logged(cmd, log: Path, env: dict, cwd=None):
    """Run ``cmd`` with its output appended to ``log``; SystemExit naming the log if it fails."""
    with open(log, "a") as out:
        done = subprocess.run(cmd, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
    if done.returncode:
        tail = "".join(log.read_text().splitlines(keepends=True)[-5:])
        raise SystemExit(f"{' '.join(map(str, cmd))} exited {done.returncode}; {log}:\n{tail}")


# --------------------------------------------------------------------------- fit files


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
        return "{ " + items + " }"
    raise TypeError(f"no TOML for {value!r}")


def toml_text(cfg: dict) -> str:
    """TOML of a fit specification's tables (scalars, ``[tables]``, ``[[arrays of tables]]``)."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in cfg.items() if not _table(v)]
    for key, value in cfg.items():
        tables = [value] if isinstance(value, dict) else value if _table(value) else []
        head = f"[{key}]" if isinstance(value, dict) else f"[[{key}]]"
        for table in tables:
            lines += ["", head] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def _table(value) -> bool:
    return isinstance(value, dict) or (
        isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)
    )


def method_settings(method: str, budget_cost: float) -> dict:
    """The ``[method]`` keys a jdem method sets over the fit file's."""
    if method == "cma-es":
        return {"optimizer": "cma-es", "budget": budget_cost, "max_iterations": 100_000}
    estimator = method.removeprefix("lm-").removesuffix(BROYDEN)
    return {
        "optimizer": "levenberg-marquardt",
        "estimator": estimator,
        "budget": budget_cost,
        "max_iterations": 100_000,
        **({"broyden": True} if method.endswith(BROYDEN) else {}),
    }


DROPPED = (
    "estimator",
    "optimizer",
    "window",
    "smoothed_trials",
    "broyden",
    "budget",
    "max_iterations",
)
"""The fit file's method keys a method replaces (a window or smoothed trials belong to one
estimator)."""


def derived_fit(fit_path: Path, spec, settings: dict) -> str:
    """The fit file ``fit_path`` with ``settings`` in ``[method]`` and absolute paths."""
    cfg = tomllib.loads(fit_path.read_text())
    kept = {k: v for k, v in cfg.get("method", {}).items() if k not in DROPPED}
    cfg["method"] = {**kept, **settings}
    for raw, e in zip(cfg["experiments"], spec.experiments, strict=True):
        for key in ("scene", "data"):
            path = Path(getattr(e, key))
            raw[key] = str(path.resolve()) if path.exists() else str(path)
    return toml_text(cfg)


# --------------------------------------------------------------------------- the methods


def errors(values, truth) -> list:
    """|log(value / truth)| per coefficient of each row of ``values``."""
    return np.abs(np.log(np.asarray(values, float) / np.asarray(truth, float))).tolist()


def method_fit(method, fit_path, spec, budget_runs) -> str:
    """The fit file that ``method`` runs at ``budget_runs`` member runs."""
    budget_cost = budget_runs / len(spec.experiments)
    return derived_fit(fit_path, spec, method_settings(method, budget_cost))


def run_fit_method(method, fit_path, spec, work, budget_runs, truth) -> dict:
    """One ``jdem calibrate`` method on the fit file (resumed if its fit file is unfinished)."""
    import h5py

    text = method_fit(method, fit_path, spec, budget_runs)
    derived, out = work / f"{method}.toml", work / f"{method}.fit.h5"
    derived.write_text(text)
    cmd = [sys.executable, "-m", "jdem.cli", "calibrate", str(derived), "-o", str(out)]
    state = None
    if out.is_file():
        with h5py.File(out) as f:
            state = (f.attrs.get("spec") == text, str(f.attrs.get("status", "")))
    if state and state[0] and state[1] == "complete":
        print(f"{method}: {out} is complete", flush=True)
    else:
        if state:
            resumable = state[0] and state[1].startswith(("interrupted", "running"))
            cmd.append("--resume" if resumable else "--force")
        print(f"{method}: {' '.join(cmd[2:])}", flush=True)
        run_logged(cmd, work / f"{method}.log", env=_jdem_env())
    return fit_result(method, out, spec, truth)


def _comparable(text: str) -> dict:
    """A fit specification without what may differ between equal fits: its title, its
    experiments' file paths (their contents are compared by fingerprint) and
    ``max_iterations`` (the budget stops a peer)."""
    cfg = tomllib.loads(text)
    cfg.pop("title", None)
    cfg.get("method", {}).pop("max_iterations", None)
    for e in cfg.get("experiments", []):
        e.pop("scene", None)
        e.pop("data", None)
    return cfg


def reused_fit(method, out: Path, fit_path, spec, budget_runs) -> Path:
    """Check that the complete fit file ``out`` is ``method``'s fit at ``budget_runs`` (the fit
    file's settings with the method's, the same data and scenes, stopped by its budget): a
    study that ran it already need not run it again (``--reuse``)."""
    import h5py

    from jdem.calibrate.fit import changed_inputs
    from jdem.calibrate.spec import flat_keys

    where = f"--reuse {method}={out}"
    if not out.is_file():
        raise SystemExit(f"{where}: no such file")
    with h5py.File(out) as f:
        status = str(f.attrs.get("status", ""))
        stored, inputs = str(f.attrs.get("spec", "")), json.loads(f.attrs.get("inputs", "{}"))
    if status != "complete":
        raise SystemExit(f"{where}: its status is {status!r}, not 'complete'")
    mine = flat_keys(_comparable(method_fit(method, fit_path, spec, budget_runs)))
    theirs = flat_keys(_comparable(stored))
    differ = sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))
    if differ:
        raise SystemExit(f"{where}: its fit specification differs in {', '.join(differ)}")
    other = changed_inputs(spec, inputs)
    if other:
        raise SystemExit(f"{where}: it read other files for {', '.join(other)}")
    cost = json.loads(out.with_suffix(".json").read_text())["cost_forward_runs"]
    budget = mine["method.budget"]
    if cost < budget:
        raise SystemExit(f"{where}: it stopped at {cost:g} of its budget {budget:g}")
    return out


def fit_result(method, out: Path, spec, truth) -> dict:
    """The curve, final values and coverage of ``method``'s complete fit file ``out``."""
    import h5py

    with h5py.File(out) as f:
        history = {k: f["history"][k][()] for k in f["history"]}
    result = json.loads(out.with_suffix(".json").read_text())
    key = "mean" if "mean" in history else "theta"  # CMA-ES: its distribution mean
    values = np.asarray(spec.space.values(np.asarray(history[key], float)))
    names = spec.space.names
    final, covered = {}, {}
    for n, t in zip(names, truth, strict=True):
        p = result["parameters"][n]
        final[n] = {
            "value": p["value"],
            "error_log": abs(math.log(p["value"] / t)),
            "identifiability": p["identifiability"],
            "interval_95": p["interval_95"],
        }
        covered[n] = p["interval_95"][0] <= t <= p["interval_95"][1] if p["identified"] else None
    kept = ("combination", "information", "information_se", "value", "interval_95", "sigma_log")
    return {
        "method": method,
        "curve": {
            "member_runs": history["runs"].tolist(),
            "cost_forward_runs": history["cost"].tolist(),
            "values": values.tolist(),
            "error_log": errors(values, truth),
        },
        "final": final,
        "covered_95": covered,
        "directions": [
            {k: d[k] for k in kept} for d in result["directions"] if d["status"] == "identified"
        ],
        "member_runs": int(result["member_runs"]),
        "cost_forward_runs": result["cost_forward_runs"],
        "uncertainty": result["uncertainty_method"],
        "uncertainty_cost_forward_runs": result["uncertainty_cost_forward_runs"],
        "loss": result["loss"],
        "method_settings": result["method"],
        "fit_file": str(out),
    }


def analysed(method: str, done: dict, work: Path, spec, truth) -> dict:
    """A done method's result, analysed again from the files its run kept (its fit file, or
    GrainLearning's work folder), so that a re-run reports with the current analysis."""
    if method == "grainlearning":
        result = grainlearning_result(work / "grainlearning", spec, truth, done["version"])
    else:
        result = fit_result(method, Path(done["fit_file"]), spec, truth)
    return result | {"run_settings": done["run_settings"]}


def run_grainlearning(fit_path, spec, work, budget_runs, truth, args) -> dict:
    """GrainLearning's iterative Bayesian filter on the fit file, through its driver script."""
    from jdem.calibrate.fit import build_problem

    python, version = env_python()
    problem, _ = build_problem(spec, log=lambda line: None)  # no compile: the sizes only
    per_sample = sum(e.members for e in problem.experiments)
    samples = budget_runs // (per_sample * args.gl_iterations)
    if samples < 2:
        raise SystemExit(
            f"--budget {budget_runs}: {args.gl_iterations} GrainLearning iterations of "
            f"{per_sample} member runs per sample leave fewer than 2 samples per iteration"
        )
    space = spec.space
    log = [c.transform == "log" for c in space.coefficients]
    ends = np.asarray([[c.lower, c.upper] for c in space.coefficients], float)
    ends = np.where(np.asarray(log)[:, None], np.log(ends), ends)
    inset = INSIDE * (ends[:, 1] - ends[:, 0])
    folder = work / "grainlearning"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    config = {
        "names": list(space.names),
        "log": log,
        "lower": (ends[:, 0] + inset).tolist(),
        "upper": (ends[:, 1] - inset).tolist(),
        "residuals": problem.size,
        "samples": int(samples),
        "member_runs_per_sample": per_sample,
        "iterations": args.gl_iterations,
        "ess_target": args.gl_ess,
        "components": args.gl_components,
        "seed": args.seed,
        "failed_residual": FAILED_RESIDUAL,
        "fit": str(fit_path),
        "jdem": [sys.executable, "-m", "jdem.cli"],
        "pythonpath": _jdem_env()["PYTHONPATH"],
    }
    (folder / "driver.py").write_text(DRIVER)
    (folder / "config.json").write_text(json.dumps(config, indent=1))
    print(f"grainlearning {version}: {args.gl_iterations} x {samples} samples", flush=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run_logged([str(python), "driver.py", "config.json"], folder / "driver.log", env, folder)
    return grainlearning_result(folder, spec, truth, version)


def grainlearning_result(folder: Path, spec, truth, version: str) -> dict:
    """The curve, final posterior and coverage of the GrainLearning run kept in ``folder``
    (its ``config.json`` and the driver's ``result.json``)."""
    config = json.loads((folder / "config.json").read_text())
    record = json.loads((folder / "result.json").read_text())
    samples, log = config["samples"], np.asarray(config["log"])
    per_sample = config["member_runs_per_sample"]
    psi_truth = np.where(log, np.log(truth), truth)
    runs, means, covs = [], [], []
    for i, it in enumerate(record["iterations"], 1):
        w, psi = np.asarray(it["posterior"]), np.asarray(it["samples"])
        mean = w @ psi
        means.append(mean)
        covs.append((psi - mean).T @ (w[:, None] * (psi - mean)))
        runs.append(i * samples * per_sample)
    stds = [np.sqrt(np.diag(c)) for c in covs]
    top = obs_max(config["residuals"])
    values = [np.where(log, np.exp(m), m) for m in means]
    last = record["iterations"][-1]
    best = np.asarray(last["samples"])[int(np.argmax(last["posterior"]))]
    final, covered = {}, {}
    for i, (n, t) in enumerate(zip(spec.space.names, truth, strict=True)):
        final[n] = {
            "value": float(values[-1][i]),
            "error_log": abs(math.log(values[-1][i] / t)),
            "posterior_sd": float(stds[-1][i]),
            "most_probable": float(np.exp(best[i]) if log[i] else best[i]),
        }
        covered[n] = bool(abs(means[-1][i] - psi_truth[i]) <= 1.96 * stds[-1][i])
    return {
        "method": "grainlearning",
        "version": version,
        "settings": {k: config[k] for k in ("samples", "iterations", "ess_target", "components")}
        | {"sampling": "halton, then a Bayesian Gaussian mixture (full covariance)"},
        "curve": {
            "member_runs": runs,
            "cost_forward_runs": [r / len(spec.experiments) for r in runs],
            "values": [v.tolist() for v in values],
            "error_log": errors(values, truth),
        },
        "sigma": [it["sigma"] for it in record["iterations"]],
        # its likelihood is exp(-L / temperature): the data's own is exp(-L) (temperature 1)
        "temperature": [it["sigma"] * top**2 for it in record["iterations"]],
        "effective_sample_size": [
            float(1.0 / np.sum(np.square(it["posterior"]))) for it in record["iterations"]
        ],
        "final": final,
        "covered_95": covered,
        "posterior_covariance_log": covs[-1].tolist(),
        "member_runs": runs[-1],
        "cost_forward_runs": runs[-1] / len(spec.experiments),
        "lowest_loss": float(min(min(it["loss"]) for it in record["iterations"])),
    }


# --------------------------------------------------------------------------- the comparison


def identified(results: dict, names) -> list[str]:
    """The coefficients every jdem fit among ``results`` calls identified (all of them when no
    fit ran): the errors are compared on these."""
    fits = [r for m, r in results.items() if m != "grainlearning"]
    return [n for n in names if all(r["final"][n]["identifiability"] == "identified" for r in fits)]


def reach(errors, target: float) -> int | None:
    """The index of the point of ``errors`` (one per point of a curve) after which they stay
    at most ``target`` (None: they do not end there)."""
    reached = None
    for i, err in enumerate(errors):
        reached = (i if reached is None else reached) if err <= target else None
    return reached


def compare(results: dict, names) -> dict:
    """Each method's final largest error over the identified coefficients and, against
    CMA-ES, the member runs after which it stays within CMA-ES's final accuracy (the target:
    at most half of CMA-ES's runs)."""
    kept = identified(results, names)
    columns = [names.index(n) for n in kept]
    out = {"identified": kept, "methods": {}}
    if not kept:
        return out

    def final(r):
        return max(r["final"][n]["error_log"] for n in kept)

    cma = results.get("cma-es")
    for method, r in results.items():
        entry = {
            "final_max_error_log": final(r),
            "member_runs": r["member_runs"],
            "cost_forward_runs": r["cost_forward_runs"],
            "covered_95": {n: r["covered_95"][n] for n in kept},
        }
        if cma and method != "cma-es":
            worst = [max(e[i] for i in columns) for e in r["curve"]["error_log"]]
            i = reach(worst, final(cma))
            runs = None if i is None else int(r["curve"]["member_runs"][i])
            entry["member_runs_to_cma_es_accuracy"] = runs
            entry["cost_to_cma_es_accuracy"] = (
                None if i is None else r["curve"]["cost_forward_runs"][i]
            )
            entry["within_half_of_cma_es"] = runs is not None and runs <= cma["member_runs"] / 2
        out["methods"][method] = entry
    return out


def psi(space, values) -> np.ndarray:
    """The coordinates (log value, or value) of coefficient ``values`` (..., P) in which the
    fits state their directions."""
    log = np.asarray([c.transform == "log" for c in space.coefficients])
    values = np.asarray(values, float)
    return np.where(log, np.log(np.where(log, values, 1.0)), values)


def along_directions(results: dict, space, truth) -> list[dict]:
    """Every direction that a jdem fit among ``results`` identifies, with each method's signed
    error along it (w . (psi - psi_truth), w the direction's unit combination) after every
    iteration and at its final values, whether the method's uncertainty covers the truth
    along it (the identifying fit: its 95 % interval; GrainLearning: its posterior mean within
    1.96 posterior standard deviations) and, against CMA-ES, the member runs after which the
    error stays within CMA-ES's final error along it (the curve's points, then the final
    values at the method's total member runs)."""
    names, psi_truth = space.names, psi(space, truth)
    finals = {m: psi(space, [r["final"][n]["value"] for n in names]) for m, r in results.items()}
    out = []
    for owner, r in results.items():
        for d in r.get("directions", []):
            w = np.asarray([d["combination"][n] for n in names])
            at_truth = float(w @ psi_truth)
            low, high = d["interval_95"]
            entry = {
                "identified_by": owner,
                "combination": d["combination"],
                "information": d["information"],
                "information_se": d["information_se"],
                "truth": at_truth,
                "interval_95": d["interval_95"],
                "covered_95": bool(low <= at_truth <= high),
                "methods": {},
            }
            for method, q in results.items():
                error = (psi(space, q["curve"]["values"]) - psi_truth) @ w
                entry["methods"][method] = {
                    "member_runs": q["curve"]["member_runs"] + [q["member_runs"]],
                    "error": error.tolist() + [float(w @ (finals[method] - psi_truth))],
                }
            if "grainlearning" in results:
                gl = entry["methods"]["grainlearning"]
                cov = np.asarray(results["grainlearning"]["posterior_covariance_log"])
                gl["posterior_sd"] = float(np.sqrt(w @ cov @ w))
                gl["covered_95"] = abs(gl["error"][-1]) <= 1.96 * gl["posterior_sd"]
            if "cma-es" in results:
                target = abs(entry["methods"]["cma-es"]["error"][-1])
                half = results["cma-es"]["member_runs"] / 2
                for method, e in entry["methods"].items():
                    if method == "cma-es":
                        continue
                    i = reach(np.abs(e["error"]), target)
                    e["member_runs_to_cma_es_accuracy"] = None if i is None else e["member_runs"][i]
                    e["within_half_of_cma_es"] = i is not None and e["member_runs"][i] <= half
            out.append(entry)
    return out


def directions_figure(directions: list[dict], path: Path) -> None:
    """The error along each identified direction against member runs, one panel per
    direction, a line per method (its final values last), CMA-ES's final error shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(directions), figsize=(5 * len(directions), 3.6), squeeze=False)
    for ax, d in zip(axes[0], directions, strict=True):
        for method, e in d["methods"].items():
            ax.plot(e["member_runs"], e["error"], "o-", ms=3, label=method)
        cma = d["methods"].get("cma-es")
        if cma:
            bound = abs(cma["error"][-1])
            ax.axhspan(-bound, bound, color="0.9", zorder=0, label="CMA-ES's final error")
        ax.axhline(0.0, color="k", lw=0.5)
        terms = sorted(d["combination"].items(), key=lambda kv: -abs(kv[1]))[:3]
        label = " ".join(f"{v:+.2f} {n.split('.', 1)[-1]}" for n, v in terms)
        ax.set(
            xlabel="member runs",
            ylabel="w . ln(value / truth)",
            title=textwrap.fill(
                f"identified by {d['identified_by']}: {label}", 56, break_on_hyphens=False
            ),
        )
        ax.title.set_fontsize(8)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def losses_at(fit_path, spec, points: dict, work: Path, fresh: int = 0) -> dict:
    """The fit's own loss at each of ``points`` ({label: values}), by one ``jdem calibrate
    --evaluate`` (the truth and every method's final values: a method whose loss is below the
    truth's found what the data say; the rest of its error is the data's); ``fresh`` > 0: on
    that many packings after the fit's own (``--fresh``), which no method chose its point on."""
    import csv

    stem = "final_points" + (f".fresh{fresh}" if fresh else "")
    kept = work / f"{stem}.json"
    if kept.is_file() and json.loads(kept.read_text())["points"] == points:
        return json.loads(kept.read_text())["loss"]
    table, out = work / f"{stem}.csv", work / f"{stem}.evaluated.csv"
    with open(table, "w", newline="") as f:
        rows = csv.writer(f)
        rows.writerow(spec.space.names)
        rows.writerows([[repr(float(v)) for v in values] for values in points.values()])
    cmd = [sys.executable, "-m", "jdem.cli", "calibrate", str(fit_path), "--evaluate", str(table)]
    cmd += ["-o", str(out), "--force"] + (["--fresh", str(fresh)] if fresh else [])
    run_logged(cmd, work / f"{stem}.log", _jdem_env())
    with open(out) as f:
        loss = dict(zip(points, [float(row["loss"]) for row in csv.DictReader(f)], strict=True))
    kept.write_text(json.dumps({"points": points, "loss": loss}, indent=1) + "\n")
    return loss


def moved_to_truth(directions: list, finals: dict, space, truth) -> dict:
    """{"METHOD at the truth along OWNER": values}: each method's final values moved along each
    identified direction w (OWNER's) until w . psi is the truth's, the rest unchanged (left out
    where that leaves the box). Its loss against the method's own on fresh packings says
    whether the data ask for the method's error along w or for the truth."""
    log = np.asarray([c.transform == "log" for c in space.coefficients])
    low = np.asarray([c.lower for c in space.coefficients])
    high = np.asarray([c.upper for c in space.coefficients])
    psi_truth, out = psi(space, truth), {}
    for d in directions:
        w = np.asarray([d["combination"][n] for n in space.names])
        for method, values in finals.items():
            p = psi(space, values)
            p = p + (w @ (psi_truth - p)) * w
            moved = np.where(log, np.exp(p), p)
            if np.all((low < moved) & (moved < high)):
                out[f"{method} at the truth along {d['identified_by']}"] = moved.tolist()
    return out


def reuse_argument(given: list, methods: list) -> dict:
    """{method: fit file} of the ``--reuse METHOD=FIT.h5`` options, each a jdem method asked
    for."""
    out = {}
    for item in given:
        method, sep, path = item.partition("=")
        if not sep or method not in methods or method == "grainlearning":
            raise SystemExit(
                f"--reuse {item!r}: give METHOD=FIT.h5, METHOD one of the jdem methods in "
                f"--methods ({', '.join(m for m in methods if m != 'grainlearning')})"
            )
        out[method] = Path(path).resolve()
    return out


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("fit", nargs="?", help="fit specification (docs/FIT.md)")
    p.add_argument("--truth", help="JSON file {coefficient: true value}")
    p.add_argument(
        "--setup",
        action="store_true",
        help=f"only make the GrainLearning environment ({ENV.name}: a venv, {GRAINLEARNING})",
    )
    p.add_argument("--budget", type=positive(int), default=120, help="member runs per method")
    p.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="comma list of grainlearning, cma-es, lm-"
        + ", lm-".join(ESTIMATORS)
        + f" (each lm- method also with the suffix {BROYDEN})",
    )
    p.add_argument("--gl-iterations", type=positive(int), default=4, help="GrainLearning")
    p.add_argument(
        "--gl-ess", type=float, default=0.3, help="GrainLearning's target effective sample size"
    )
    p.add_argument(
        "--gl-components", type=positive(int), default=2, help="Gaussian-mixture components"
    )
    p.add_argument("--seed", type=int, default=0, help="GrainLearning's resampling seed")
    p.add_argument("--work", help="work folder (default benchmarks/results/peers/FIT)")
    p.add_argument(
        "--reuse",
        action="append",
        default=[],
        metavar="METHOD=FIT.h5",
        help="a method's complete fit file that a study has run (checked to be that method's "
        "fit of this fit file at this budget): read, not run again",
    )
    out_argument(p, "peers")
    return p


def main(argv=None) -> int:
    from jdem.calibrate.spec import load_fit

    args = parser().parse_args(argv)
    if args.setup:
        python, version = env_python()
        print(f"grainlearning {version} in {python}")
        return 0
    if not (args.fit and args.truth):
        raise SystemExit("give a fit file and --truth TRUTH.json (or --setup)")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    known = ("grainlearning", "cma-es", *(f"lm-{e}{b}" for e in ESTIMATORS for b in ("", BROYDEN)))
    unknown = [m for m in methods if m not in known]
    if unknown:
        raise SystemExit(f"--methods: unknown {unknown}; choose from {', '.join(known)}")
    fit_path = Path(args.fit).resolve()
    spec = load_fit(fit_path)
    given = json.loads(Path(args.truth).read_text())
    missing = [n for n in spec.space.names if n not in given]
    if missing:
        raise SystemExit(f"--truth {args.truth}: no value for {', '.join(missing)}")
    truth = [float(given[n]) for n in spec.space.names]
    work = Path(args.work) if args.work else RESULTS / "peers" / fit_path.stem
    work.mkdir(parents=True, exist_ok=True)
    common = {
        "fit_sha256": hashlib.sha256(fit_path.read_bytes()).hexdigest(),
        "truth": dict(zip(spec.space.names, truth, strict=True)),
        "budget_member_runs": args.budget,
    }
    reuse = reuse_argument(args.reuse, methods)
    results = {}
    for method in methods:
        if method in reuse:
            out = reused_fit(method, reuse[method], fit_path, spec, args.budget)
            results[method] = fit_result(method, out, spec, truth) | {"reused": str(out)}
            continue
        settings = dict(common)
        if method == "grainlearning":
            keys = ("gl_iterations", "gl_ess", "gl_components", "seed")
            settings.update({k: getattr(args, k) for k in keys})
        stored = work / f"{method}.json"
        if stored.is_file():
            done = json.loads(stored.read_text())
            if done.get("run_settings") == settings:
                print(f"{method}: done ({stored})", flush=True)
                results[method] = analysed(method, done, work, spec, truth)
                continue
        if method == "grainlearning":
            result = run_grainlearning(fit_path, spec, work, args.budget, truth, args)
        else:
            result = run_fit_method(method, fit_path, spec, work, args.budget, truth)
        result["run_settings"] = settings
        stored.write_text(json.dumps(result, indent=1) + "\n")
        results[method] = result
    names = list(spec.space.names)
    summary = compare(results, names)
    summary["directions"] = along_directions(results, spec.space, truth)
    points = {"truth": truth} | {
        m: [r["final"][n]["value"] for n in names] for m, r in results.items()
    }
    summary["loss"] = losses_at(fit_path, spec, points, work)
    finals = {m: v for m, v in points.items() if m != "truth"}
    fresh_points = points | moved_to_truth(summary["directions"], finals, spec.space, truth)
    fresh = spec.method["uncertainty_members"]
    summary["fresh_packings"] = fresh
    summary["loss_fresh"] = losses_at(fit_path, spec, fresh_points, work, fresh=fresh)
    for d in summary["directions"]:
        for method, e in d["methods"].items():
            e["loss_fresh"] = summary["loss_fresh"][method]
            e["loss_fresh_at_truth_along"] = summary["loss_fresh"].get(
                f"{method} at the truth along {d['identified_by']}"
            )
    print(f"compared on the identified coefficients: {', '.join(summary['identified'])}")
    for method, entry in summary["methods"].items():
        print(f"{method}: {json.dumps(entry)}", flush=True)
    print(f"loss (the fit's own) at: {json.dumps(summary['loss'])}", flush=True)
    print(f"loss on {fresh} fresh packings at: {json.dumps(summary['loss_fresh'])}", flush=True)
    for d in summary["directions"]:
        print(f"along the direction {d['identified_by']} identifies (truth {d['truth']:.3f}):")
        for method, e in d["methods"].items():
            reached = e.get("member_runs_to_cma_es_accuracy", "-")
            moved = e["loss_fresh_at_truth_along"]
            print(
                f"  {method}: final error {e['error'][-1]:+.3f}, within CMA-ES's after "
                f"{reached}; fresh loss {e['loss_fresh']:.4g}, moved to the truth along it "
                + ("(outside the box)" if moved is None else f"{moved:.4g}")
            )
    entries = summary["methods"].items()
    metrics = {f"{m}/final_max_error_log": e["final_max_error_log"] for m, e in entries}
    metrics.update({f"{m}/member_runs": e["member_runs"] for m, e in entries})
    report = {
        "command": command("peers", argv),
        "machine": machine(),
        "fit": str(fit_path),
        "truth": common["truth"],
        "budget_member_runs": args.budget,
        "methods": results,
        "summary": summary,
    }
    path = write_results(report, args.out, "peers", metrics)
    if summary["directions"]:
        directions_figure(summary["directions"], path.with_suffix(".png"))
        print(f"written {path.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
