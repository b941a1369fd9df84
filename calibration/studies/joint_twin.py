"""The reduced joint twin: the joint fit of calibration/fits/joint_seed.toml on synthetic data at
known coefficients, reduced to what a 2-core machine runs in hours (docs/VALIDATION.md).

The joint fit file's six coefficients, bounds, starts and method (smoothed Levenberg-Marquardt on
2 packings), the ensemble uncertainty on 8 fresh packings (within the cap below), and its
experiments, reduced:

- the method's profiles exact (its ``width`` dropped: :func:`jdem.calibrate.fit.profile_width`),
  as the synthetic data are: the smooth column height lies about 0.5 mm below the exact one, 4
  of the synthetic heights' sigma of 0.12 mm at a = 1 (0.03-0.07 of the measured heights' 7-16
  mm, where the joint fit keeps its width);
- the seed part at 0.4 s (as in the file), on calibration/data/seed_twin_joint_0.4s.h5 (the
  seed scene's synthetic twin at the truth below);
- the gravel column collapse at the aspect ratios 0.5 and 1 only (the ratios 2 and 3 are 80 of
  the 102 s of one forward-run equivalent);
- the Koshizuka & Oka dam break (as in the file);
- every experiment but the seed's on data made here by ``jdem synth`` at the same truth (one
  packing no fit uses, sigma from 8 packings' spread and 1 % noise): the collapse's front and
  top every 0.1 s, the dam break's water front every 0.02 s;
- at most :data:`MEMBER_RUNS` member runs of each experiment in all (:func:`plan`): the fit's
  :data:`BUDGET`, the residual weights, the ensemble uncertainty ((2P + 1) x 8), the polish
  (one Gauss-Newton step from the ensemble's Jacobian: ``method.polish``), the profiles and the
  valley's scan.

Files: the specification calibration/results/joint_twin.toml, its data
calibration/results/joint_twin.<experiment>.data.h5, the fit file joint_twin.fit.h5 (with
``jdem calibrate``'s joint_twin.fit.json and .png) and the study's report
calibration/results/joint_twin.json: truth, start, fitted values, each identified direction's
interval and whether it covers the truth, the member runs and hours spent, and what each
experiment contributed. Run (resumable: Ctrl-C or SIGTERM stops at the next safe point, and
``run`` continues from there):

    nice .venv/bin/python calibration/studies/joint_twin.py run
    .venv/bin/python calibration/studies/joint_twin.py report

The uncertainty on 16 fresh packings instead of 8 (beyond the cap: 104 member runs more of each
experiment; the 8 stored packings are reused) is ``uncertainty_members = 16`` in
calibration/results/joint_twin.toml, then, in calibration/results/:

    jdem calibrate joint_twin.toml -o joint_twin.fit.h5 --report

and ``report`` again. ``run`` also writes the truth as calibration/results/joint_twin.truth.json,
for the comparison with the peers at the fit's member runs, which reads this fit as its
``lm-smoothed``:

    python benchmarks/peers.py calibration/results/joint_twin.toml \
        --truth calibration/results/joint_twin.truth.json --budget 344 \
        --methods grainlearning,cma-es,lm-smoothed \
        --reuse lm-smoothed=calibration/results/joint_twin.fit.h5
"""

from __future__ import annotations

import json
import os
import sys
import tomllib
from pathlib import Path

import h5py
import numpy as np
from common import ROOT, write_json

JOINT = ROOT / "fits" / "joint_seed.toml"
SPEC = ROOT / "results" / "joint_twin.toml"
FIT = ROOT / "results" / "joint_twin.fit.h5"
RESULT = ROOT / "results" / "joint_twin.json"
TRUTH = ROOT / "results" / "joint_twin.truth.json"
SEED_DATA = ROOT / "data" / "seed_twin_joint_0.4s.h5"
KEEP = ("collapse_a0.5", "collapse_a1", "koshizuka_oka", "seed")
"""The joint file's experiments kept."""
SYNTH = {  # observables and sampling interval [s] of each experiment's synthetic data
    "collapse_a0.5": ("gravel_front,gravel_top", 0.1),
    "collapse_a1": ("gravel_front,gravel_top", 0.1),
    "koshizuka_oka": ("water_front", 0.02),
}
BUDGET = 86.0
"""The fit's budget in forward-run equivalents (member runs of each experiment), which stops
it: the smoothed Levenberg-Marquardt stops at the first iteration past it, at most one trial
step (2 member runs) and smoothed gradient (2P + 1 = 13 candidates, 26 runs) later."""
MAX_ITERATIONS = 100_000
"""``max_iterations``: above any the budget allows (a rejected trial is an iteration too), as
benchmarks/peers.py sets it, so that its ``--reuse`` takes this fit as its ``lm-smoothed``."""
MEMBER_RUNS = 300
"""The cap of the acceptance check (docs/VALIDATION.md): member runs of each experiment."""
UNCERTAINTY_MEMBERS = 8
"""Fresh packings of the ensemble uncertainty within the cap; the twin's specification may then
ask for more, and ``jdem calibrate ... --report`` adds them to the stored ones."""
UNIT_SECONDS = 1.8 + 6.1 + 2.5 + 11.4
"""One forward-run equivalent of the kept experiments [s], from the joint file's measured
costs (one core of the loaded 2-core machine): collapse 0.5 and 1, dam break, seed."""


def truth() -> dict:
    """The known coefficients: those of the seed's synthetic twin (every joint coefficient),
    as the scene stores them (float32: 0.1 is 0.10000000149)."""
    from jdem import read_measured

    names = joint()["parameters"]
    return {k: v for k, v in read_measured(SEED_DATA).truth.items() if k in names}


def joint() -> dict:
    return tomllib.loads(JOINT.read_text())


def plan() -> dict:
    """The planned cost in member runs of each experiment, and hours at :data:`UNIT_SECONDS`:
    the method of the twin's specification (once written: ``--report`` may add fresh packings
    to its uncertainty), and whether it keeps the cap of :data:`MEMBER_RUNS`."""
    p = len(joint()["parameters"])
    if SPEC.is_file():
        m = tomllib.loads(SPEC.read_text())["method"]
    else:  # the method spec_text will write
        m = {**joint()["method"], "uncertainty_members": UNCERTAINTY_MEMBERS}
    parts = {
        "timing run": 1,
        "residual weights": m["members"],
        "fit": BUDGET + m["members"] * (2 * p + 2),
        "ensemble uncertainty": (2 * p + 1) * m["uncertainty_members"],
        "chi2 at the fit, its polish and the start's profiles": 3 * m["members"],
        "valley scan (at most: 6 points per coefficient not identified)": 6 * p * m["members"],
    }
    total = sum(parts.values())
    hours = total * UNIT_SECONDS / 3600.0
    return {"parts": parts, "total": total, "hours": hours, "within_cap": total <= MEMBER_RUNS}


def data_file(name: str, exp: dict, known: dict) -> Path:
    """Experiment ``name``'s synthetic data at ``known`` (``jdem synth``, made once), every
    known coefficient that its scene has set; its stored truth checked against ``known``."""
    from jdem import cli, load_scene, read_measured
    from jdem.params import ParamPathError, get_leaf

    path = SEED_DATA if name == "seed" else ROOT / "results" / f"joint_twin.{name}.data.h5"
    if not path.is_file():
        observables, every = SYNTH[name]
        params = load_scene(exp["scene"]).params
        sets = dict(exp.get("set", {}))
        for key, value in known.items():
            try:
                get_leaf(params, key)
            except ParamPathError:
                continue  # a coefficient this scene does not have
            sets[key] = value
        args = ["synth", exp["scene"], "-o", str(path)]
        args += [a for k, v in sets.items() for a in ("--set", f"{k}={v!r}")]
        args += ["--observables", observables, "--every", str(every), "--members", "8"]
        if cli.main(args):
            raise SystemExit(f"jdem synth {name} failed")
    stored = read_measured(path).truth
    wrong = {k: v for k, v in stored.items() if k in known and not np.isclose(v, known[k])}
    if wrong:
        raise SystemExit(f"{path}: its truth {wrong} is not the twin's {known}")
    return path


def _value(v) -> str:
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + " }"
    return json.dumps(v)


def spec_text(known: dict) -> str:
    """The joint file reduced (see the module doc)."""
    src = joint()
    lines = ['title = "reduced joint twin of the seed\'s whole model"', "", "[parameters]"]
    lines += [f"{json.dumps(n)} = {_value(e)}" for n, e in src["parameters"].items()]
    method = {
        **{k: v for k, v in src["method"].items() if k != "width"},  # exact profiles
        "budget": BUDGET,
        "max_iterations": MAX_ITERATIONS,
        "uncertainty_members": UNCERTAINTY_MEMBERS,
    }
    lines += ["", "[method]", *(f"{k} = {_value(v)}" for k, v in method.items())]
    for exp in src["experiments"]:
        name = exp["name"]
        if name not in KEEP:
            continue
        data = data_file(name, exp, known)
        lines += ["", "[[experiments]]", f"name = {json.dumps(name)}"]
        lines += [f"scene = {json.dumps(exp['scene'])}"]
        lines += [f"data = {json.dumps(os.path.relpath(data, SPEC.parent))}"]
        for key in ("horizon", "set"):
            if key in exp:
                lines.append(f"{key} = {_value(exp[key])}")
    return "\n".join(lines) + "\n"


def _log(line):
    print(line, flush=True)


def run():
    from jdem.calibrate.fit import run_fit
    from jdem.calibrate.spec import load_fit

    cost = plan()
    if not FIT.is_file() and not cost["within_cap"]:
        raise SystemExit(f"the plan costs {cost['total']} member runs, above {MEMBER_RUNS}")
    print(
        f"joint twin: planned cost at most {cost['total']:.0f} member runs of each of the "
        f"{len(KEEP)} experiments, {cost['hours']:.1f} h at {UNIT_SECONDS:.1f} s per "
        f"forward-run equivalent (and 8 packings of each but the seed for the data): "
        + ", ".join(f"{k} {v:g}" for k, v in cost["parts"].items()),
        flush=True,
    )
    known = truth()
    if not SPEC.is_file():  # written once: a resumed fit needs the very text it began with
        SPEC.write_text(spec_text(known))
    write_json(TRUTH, known)  # benchmarks/peers.py --truth
    spec = load_fit(SPEC)
    status = None
    if FIT.is_file():
        with h5py.File(FIT) as f:
            status = str(f.attrs.get("status"))
    if status != "complete":
        run_fit(spec, FIT, resume=status is not None, log=_log)
    payload = report()
    print(
        f"joint twin: spent {payload['member_runs_each_experiment']:.0f} member runs of each "
        f"experiment, {payload['hours']:.2f} h",
        flush=True,
    )


def covers(fit: dict, known: dict) -> list:
    """Each direction of ``fit``: its status, and for an identified one its interval and
    whether it holds the truth's combination (psi = log value)."""
    names = list(fit["parameters"])
    log_truth = np.log([known[n] for n in names])
    out = []
    for d in fit["directions"]:
        c = np.array([d["combination"][n] for n in names])
        keys = ("combination", "status", "information", "information_se", "remaining_step")
        entry = {k: d.get(k) for k in keys}
        entry["truth"] = float(c @ log_truth)
        if d["interval_95"] is not None:
            lo, hi = d["interval_95"]
            entry.update(
                value=d["value"], interval_95=[lo, hi], covers=bool(lo <= c @ log_truth <= hi)
            )
        out.append(entry)
    return out


def partial_uncertainty(known: dict) -> dict | None:
    """The ensemble uncertainty from the fresh packings an interrupted uncertainty has stored
    (``uncertainty_progress``: no run; :func:`jdem.calibrate.uncertainty.from_member_residuals`)
    at the fit's theta: its coefficients, directions with coverage, quantile and each
    experiment's contributions; the valley scan is not part of it. None with fewer than 3."""
    from types import SimpleNamespace

    from jdem import read_measured
    from jdem.calibrate import uncertainty
    from jdem.calibrate.spec import load_fit

    with h5py.File(FIT) as f:
        g = f.get("uncertainty_progress")
        if g is None or g["member_residuals"].shape[1] < 3:
            return None
        z, theta, step = g["member_residuals"][()], g["theta"][()], float(g["uncertainty_step"][()])
        chi2 = 2.0 * float(f["history/loss"][-1])
    spec = load_fit(SPEC)
    unc = uncertainty.from_member_residuals(
        z, spec.space, theta, spec.method["members"], chi2, step
    )
    sizes = []  # each experiment's residuals, in the fit's order
    for exp in joint()["experiments"]:
        if exp["name"] in KEEP:
            data = read_measured(data_file(exp["name"], exp, known))
            sizes.append(sum(len(s.value) for s in data.series.values()))  # every series
    if sum(sizes) != z.shape[2]:
        raise SystemExit(f"the data hold {sum(sizes)} residuals, the fit {z.shape[2]}")
    rows = [SimpleNamespace(name=n, size=k) for n, k in zip(KEEP, sizes, strict=True)]
    fit = {
        "parameters": unc.as_dict(),
        "directions": unc.directions(),
    }
    return {
        "fresh_packings": int(z.shape[1]),
        "values": dict(zip(spec.space.names, map(float, unc.values), strict=True)),
        "parameters": fit["parameters"],
        "directions": covers(fit, known),
        "quantile_95": unc.quantile_95,
        "quantile_dof": unc.quantile_dof,
        "reduced_chi2_fresh": unc.chi2_fresh / unc.dof,
        "contributions": uncertainty.contributions(unc, SimpleNamespace(experiments=rows)),
        "missing": "the valley scan, the profiles and fit.json (the fit is not complete)",
    }


def report() -> dict:
    known = truth()
    src = joint()
    start = {n: e["start"] for n, e in src["parameters"].items()}
    payload = {
        "fit_file": str(FIT.relative_to(ROOT.parent)),
        "experiments": list(KEEP),
        "truth": {n: known[n] for n in start},
        "start": start,
        "plan": plan(),
    }
    fit_json = FIT.with_suffix(".json")
    status = None
    if FIT.is_file():
        with h5py.File(FIT) as f:
            status = str(f.attrs.get("status"))
            hist = {k: f["history"][k][()] for k in f["history"]} if "history" in f else {}
            wall = float(f.attrs.get("wall_seconds", 0.0))
    payload["status"] = status
    if status == "complete" and fit_json.is_file():
        fit = json.loads(fit_json.read_text())
        with h5py.File(FIT) as f:  # every fresh packing's runs, also those of an earlier report
            candidates, fresh = f["result/member_residuals"].shape[:2]
        members = tomllib.loads(SPEC.read_text())["method"]["members"]
        spent = {  # member runs of each experiment
            "timing run": 1,
            "residual weights": fit["residual_weights"]["cost_forward_runs"],
            "fit": fit["cost_forward_runs"],
            "ensemble uncertainty": candidates * fresh,
            "chi2 at the fit and the start's profiles": 2 * members,
            "polish": fit.get("polish", {}).get("cost_forward_runs", 0.0),
            "valley scan": fit["valley"]["scan_cost_forward_runs"],
        }
        runs = sum(spent.values())
        payload.update(
            fitted={n: p["value"] for n, p in fit["parameters"].items()},
            parameters=fit["parameters"],
            error_log=fit.get("error_log"),
            covered_95=fit.get("covered_95"),
            directions=covers(fit, known),
            quantile_95=fit["quantile_95"],
            reduced_chi2_fresh=fit.get("reduced_chi2_fresh"),
            contributions=fit["contributions"],
            valley=fit["valley"]["message"],
            polish=fit.get("polish"),
            spent=spent,
            member_runs_each_experiment=runs,
            within_cap=runs <= MEMBER_RUNS,
            hours=(fit["wall_seconds"] + fit.get("report_wall_seconds", 0.0)) / 3600.0,
        )
    elif hist:  # a fit under way: how far it got, and its uncertainty so far
        last = {k: v[-1] for k, v in hist.items()}
        names = list(start)
        payload.update(
            iterations=int(last["iteration"]),
            accepted=int(np.sum(hist["accepted"])) if "accepted" in hist else None,
            last_values=dict(zip(names, map(float, last["values"]), strict=True)),
            last_loss=float(last["loss"]),
            member_runs_each_experiment=float(last["cost"]),
            hours=wall / 3600.0,
            uncertainty_so_far=partial_uncertainty(known),
        )
    else:
        payload.update(member_runs_each_experiment=0.0, hours=0.0)
    write_json(RESULT, payload)
    return payload


if __name__ == "__main__":
    {"run": run, "report": report}[sys.argv[1] if len(sys.argv) > 1 else "report"]()
