"""Does the reported uncertainty cover the truth? Twins of a 30 mm slice of the seed scene
(docs/VALIDATION.md, "Coverage and the design, on twins").

Scene: calibration/studies/scenes/seed_slice.toml (the seed's dam break with one pillar, 60
gravel and 180 water particles), 0.4 s, the box of common.BOUNDS. For each of N twins (the
truths a, b, c of common.TRUTHS, then truths drawn log-uniformly over the inner 80 % of the
box) synthetic data of every measurement are made once (``jdem synth``: a packing no fit uses,
sigma from 8 packings' spread plus 1 % noise), then:

1. ``current``: a fit of the seed's current observables (captured fraction, outflow volume,
   water front), for the truths a, b and c: which coefficients these data identify;
2. ``design``: ``jdem design`` on twin a's current fit, at its start, with every other
   synthetic series as a candidate (their sigma the data's): the smallest added set;
3. ``designed``: a fit of the current observables and the designed set, for every twin;
4. ``predicted``: the design again at each designed fit's result, for the truths a, b and c:
   the information it predicts along each eigen-direction for the designed fit's series,
   against what that fit measured on its fresh packings (:func:`compare`).

Every fit is an ordinary ``jdem calibrate`` fit (CMA-ES from the box's centre, 2 packings, the
"auto" uncertainty: the ensemble one on this chaotic scene), its specification and fit file
under calibration/studies/cache/coverage/ (resumable: a stopped study continues where it
stopped). ``report`` recomputes every complete fit's uncertainty from the fresh packings'
residuals its fit file keeps (no run: the intervals of the current uncertainty code, Student-t
on M - 1 degrees of freedom), counts, over the designed fits, the identified directions and
coefficients whose 95 % interval covers the truth, with the Clopper-Pearson 95 % interval of that
rate, and writes calibration/results/coverage.json. ``polish`` takes each designed fit's
closing Gauss-Newton polish (:func:`jdem.calibrate.fit.polish`: where a direction is identified,
the fit's residuals, 2 member runs, and at most one evaluation more), cached beside the fit;
``report`` then counts the polished fits' coverage too (``polished``). Run:

    .venv/bin/python calibration/studies/coverage.py run [N [SHARD SHARDS]]   # default N = 20
    .venv/bin/python calibration/studies/coverage.py polish [N]   # each designed fit polished
    .venv/bin/python calibration/studies/coverage.py report

(``run 20 0 2`` and ``run 20 1 2`` side by side use two cores: each takes every other twin.)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import h5py
import numpy as np
from common import BOUNDS, CACHE, HERE, ROOT, TRUTHS, write_json

SCENE = HERE / "scenes" / "seed_slice.toml"
HORIZON = 0.4
EVERY = 0.02
CURRENT = ["captured_fraction", "outflow_volume", "water_front"]
LAB = [
    "water_depth@0.0375",
    "water_depth@0.075",
    "water_depth@0.1125",
    "surface_velocity@0.075",
    "pillar_force_x",
    "captured_volume@0:0.008",
    "captured_volume@0.008:0.012",
    "captured_volume@0.012:0.028",
]
"""The lab measurements tried (the default candidates of ``jdem design`` on this scene: depth
gauges at 1/4, 1/2, 3/4 of the stretch upstream of the dam, the surface velocity at its middle,
the dam force, the captured volume of each gravel size), plus the deposit profile at 0.4 s."""
DEPOSIT_TIMES = [HORIZON]
TWINS = 20
WORK = CACHE / "coverage"
RESULT = ROOT / "results" / "coverage.json"
METHOD = {"members": 2, "optimizer": "cma-es", "sigma0": 1.0, "budget": 140.0, "seed": 1}
"""CMA-ES (ahead of the gradient path at three coefficients, docs/VALIDATION.md §4) from the
centre of the box, 10 generations of 7 candidates on 2 packings."""


def truths(n: int) -> list[dict]:
    """The truths a, b, c, then ``n - 3`` drawn log-uniformly over the inner 80 % of the box."""
    rng = np.random.default_rng(2026)
    out = [TRUTHS[k] for k in "abc"]
    while len(out) < n:
        out.append(
            {
                name: float(lo * (hi / lo) ** rng.uniform(0.1, 0.9))
                for name, (lo, hi) in BOUNDS.items()
            }
        )
    return out[:n]


CENTRE = {n: float(np.sqrt(lo * hi)) for n, (lo, hi) in BOUNDS.items()}
"""Every fit's start: the centre of the box (in log)."""


def box_space():
    """The fits' parameter space: the box of common.BOUNDS, started at its centre."""
    from jdem.calibrate.space import Coefficient, ParameterSpace

    return ParameterSpace(tuple(Coefficient(n, *BOUNDS[n], CENTRE[n]) for n in BOUNDS))


def fit_dt() -> float:
    from jdem.calibrate.fit import fit_dt as corner_dt

    return corner_dt(str(SCENE), {}, box_space())[0]


def data_file(k: int, truth: dict, dt: float) -> Path:
    """Twin ``k``'s synthetic data (made once): every current and lab series."""
    from jdem import load_scene, write_measured
    from jdem.calibrate import synth

    path = WORK / f"twin_{k:02d}.data.h5"
    if path.is_file():
        return path
    over = {"duration": HORIZON, "dt": dt}
    scene = load_scene(str(SCENE), over)
    series = synth.template(scene, CURRENT + LAB + ["deposit_height"], EVERY, DEPOSIT_TIMES)
    data = synth.synthesize(str(SCENE), {**over, **truth}, series, 8, 100 + k, 0.01, k)
    WORK.mkdir(parents=True, exist_ok=True)
    write_measured(path, data)
    return path


def spec_text(name: str, data: Path, series: list[str], start: dict | None = None) -> str:
    start = start or CENTRE
    lines = [f'title = "coverage twin {name}"', "", "[parameters]"]
    for n, (lo, hi) in BOUNDS.items():
        lines.append(f'"{n}" = {{ lower = {lo!r}, upper = {hi!r}, start = {start[n]!r} }}')
    lines += ["", "[method]", *(f"{k} = {json.dumps(v)}" for k, v in METHOD.items())]
    lines += [
        "",
        "[[experiments]]",
        'name = "slice"',
        f'scene = "{SCENE}"',
        f'data = "{data.name}"',
        f"series = {json.dumps(series)}",
        f"horizon = {HORIZON!r}",
        f"set = {{ duration = {HORIZON!r} }}",
        "",
    ]
    return "\n".join(lines)


def kept(spec: Path, text: str) -> None:
    """Write the specification ``spec`` once: a fit started from it resumes only with the very
    text it began with (a cache copied from another checkout names that checkout's scene path,
    whose content the fit file's fingerprints check)."""
    if not spec.is_file():
        spec.write_text(text)


def fitted(spec: Path) -> dict:
    """The fit of ``spec`` (run or continued as needed); its fit.json."""
    from jdem.calibrate.fit import run_fit
    from jdem.calibrate.spec import load_fit

    out = spec.with_suffix(".h5")
    report = out.with_suffix(".json")
    if out.is_file():
        with h5py.File(out) as f:
            status = str(f.attrs.get("status"))
        if status == "complete" and report.is_file():
            return json.loads(report.read_text())
        print(f"{out.name}: {status}; continuing", flush=True)
        run_fit(load_fit(spec), out, resume=True, log=_log)
    else:
        print(f"fit {spec.name}", flush=True)
        run_fit(load_fit(spec), out, log=_log)
    return json.loads(report.read_text())


def candidates_text(data: Path, exclude) -> str:
    """A candidates file: every series of ``data`` not in ``exclude``, with the data's sigma."""
    from jdem import read_measured

    lines = []
    for sid, s in read_measured(data).series.items():
        if sid in exclude:
            continue
        times = [float(s.time)] if s.coordinate_name == "x" else list(map(float, s.coordinate))
        lines += ["[[candidate]]", 'experiment = "slice"', f'observable = "{s.observable}"']
        sigma = list(map(float, s.sigma))
        lines += [f"times = {json.dumps(times)}", f"sigma = {json.dumps(sigma)}"]
        if s.coordinate_name == "x":
            lines.append(f"place = {json.dumps(list(map(float, s.coordinate)))}")
        elif s.at is not None:
            lines.append(f"place = {json.dumps(s.at)}")
        lines += [f'label = "{sid}"', ""]
    return "\n".join(lines)


def designed(spec: Path, data: Path, exclude) -> dict:
    """``jdem design`` of ``spec`` with the other series of ``data`` as candidates (once)."""
    from jdem import cli

    out = spec.with_suffix(".design.json")
    if not out.is_file():
        cands = spec.with_suffix(".candidates.toml")
        cands.write_text(candidates_text(data, exclude))
        code = cli.main(["design", str(spec), "--candidates", str(cands), "-o", str(out)])
        if code:
            raise SystemExit(f"jdem design {spec.name} failed ({code})")
    return json.loads(out.read_text())


def _log(line):
    print(line, flush=True)


def run(n: int, shard: int = 0, shards: int = 1):
    """The study's fits, those of twins k = ``shard`` mod ``shards`` (run one process per
    shard side by side; the design of twin 0 first, by whichever shard gets there)."""
    WORK.mkdir(parents=True, exist_ok=True)
    dt = fit_dt()
    every = truths(n)
    data = {k: data_file(k, t, dt) for k, t in enumerate(every)}

    def current(k):
        spec = WORK / f"twin_{k:02d}.current.toml"
        kept(spec, spec_text(f"{k} current", data[k], CURRENT))
        return fitted(spec)

    current(0)
    plan = designed(WORK / "twin_00.current.toml", data[0], CURRENT)
    series = CURRENT + plan["chosen"]
    print(f"design: {plan['statement']}; added {plan['chosen']}", flush=True)
    for k in range(shard, n, shards):
        spec = WORK / f"twin_{k:02d}.designed.toml"
        kept(spec, spec_text(f"{k} designed", data[k], series))
        result = fitted(spec)
        if k < 3:  # the design at the fit's result: the information it predicts for its series
            at = {m: result["parameters"][m]["value"] for m in BOUNDS}
            spec = WORK / f"twin_{k:02d}.predicted.toml"
            kept(spec, spec_text(f"{k} predicted", data[k], series, start=at))
            designed(spec, data[k], series)
        report(n)
    for k in [k for k in (1, 2) if k % shards == shard]:  # the twin proof's other truths
        current(k)
        report(n)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    from scipy.stats import beta

    a = 1 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def assess(fit: dict, truth: dict) -> dict:
    """Which identified coefficients and directions of ``fit`` cover ``truth``."""
    names = list(BOUNDS)
    log_truth = np.log([truth[n] for n in names])
    box = np.log([hi / lo for lo, hi in BOUNDS.values()])
    coefficients = {}
    for n, lt in zip(names, log_truth, strict=True):
        p = fit["parameters"][n]
        entry = {"status": p["identifiability"], "truth": truth[n], "value": p["value"]}
        if p["identified"]:
            lo, hi = p["interval_95"]
            entry.update(interval_95=[lo, hi], covers=bool(np.log(lo) <= lt <= np.log(hi)))
            entry["z"] = float((np.log(p["value"]) - lt) / p["sigma_log"])
        coefficients[n] = entry
    directions = []
    for d in fit["directions"]:
        c = np.array([d["combination"][n] for n in names])
        entry = {
            "combination": d["combination"],
            "status": d["status"],
            "information": d["information"],
            "information_se": d["information_se"],
            "truth": float(c @ log_truth),
        }
        if d["status"] == "identified":
            lo, hi = d["interval_95"]
            entry.update(interval_95=[lo, hi], covers=bool(lo <= c @ log_truth <= hi))
            entry["width_over_box"] = float((hi - lo) / (np.abs(c) @ box))
        directions.append(entry)
    return {
        "truth": truth,
        "coefficients": coefficients,
        "directions": directions,
        "reduced_chi2": fit.get("reduced_chi2"),
        "member_runs": fit.get("member_runs"),
        "wall_seconds": fit.get("wall_seconds"),
    }


def compare(predicted: list, measured: list) -> dict:
    """Each measured eigen-direction with the predicted one closest to it (|cosine|): both
    informations with their standard errors, and their ratio measured / predicted."""
    names = list(BOUNDS)

    def vec(d):
        return np.array([d["combination"][n] for n in names])

    rows = []
    for d in measured:
        cos = [abs(vec(d) @ vec(e)) for e in predicted]
        e = predicted[int(np.argmax(cos))]
        ratio = d["information"] / e["information"] if e["information"] > 0 else None
        rows.append(
            {
                "combination": d["combination"],
                "cosine": float(max(cos)),
                "measured": [d["information"], d["information_se"], d["status"]],
                "predicted": [e["information"], e["information_se"], e["status"]],
                "ratio": ratio,
            }
        )
    positive = [r["ratio"] for r in rows if r["ratio"] is not None and r["measured"][0] > 0]
    return {"directions": rows, "within_factor_2": all(0.5 <= r <= 2 for r in positive)}


def reanalysed(path: Path) -> dict | None:
    """The fit ``path`` (its ``.json``, ``.h5``) with its uncertainty recomputed by the current
    :func:`jdem.calibrate.uncertainty.from_member_residuals` from the fresh packings' residuals
    the fit file keeps (no run): its coefficients, directions and intervals, and the quantile
    they use. A coefficient not identified keeps the fit's own status (a one-sided bound comes
    from the fit's scan). None while the fit is not complete."""
    from jdem.calibrate.uncertainty import from_member_residuals

    report, h5 = path.with_suffix(".json"), path.with_suffix(".h5")
    if not report.is_file() or not h5.is_file():
        return None
    with h5py.File(h5) as f:
        if str(f.attrs.get("status")) != "complete":
            return None
        r = f["result"]
        z, theta, chi2 = r["member_residuals"][()], r["theta"][()], float(r["chi2"][()])
        step = float(r["uncertainty_step"][()])
    fit = json.loads(report.read_text())
    unc = from_member_residuals(z, box_space(), theta, METHOD["members"], chi2, step)
    parameters = unc.as_dict()
    for name, entry in parameters.items():
        if not entry["identified"]:
            entry["identifiability"] = fit["parameters"][name]["identifiability"]
    return {
        **fit,
        "parameters": parameters,
        "directions": unc.directions(),
        "quantile_95": unc.quantile_95,
        "quantile_dof": unc.quantile_dof,
    }


def polished(path: Path) -> dict | None:
    """The Gauss-Newton polish (:func:`jdem.calibrate.fit.polish`) of the complete fit ``path``
    (its ``.toml``, ``.h5``), set up as ``--report`` sets it up, at the fit's theta with the
    uncertainty of :func:`reanalysed`: where a direction is identified, the fit's residuals at
    its theta (``members`` runs) and, where it stopped short, one evaluation at the polished
    point. Cached as
    ``<fit>.polish.json``: the polish's record and the polished fit's coefficients, directions
    and quantile. None while the fit is not complete."""
    from jdem.calibrate import fit as jfit
    from jdem.calibrate.spec import load_fit
    from jdem.calibrate.uncertainty import from_member_residuals

    out = path.with_suffix(".polish.json")
    if out.is_file():
        return json.loads(out.read_text())
    before = reanalysed(path)
    if before is None:
        return None
    if not any(d["status"] == "identified" for d in before["directions"]):  # nothing to polish
        record = {"accepted": False, "cost_forward_runs": 0.0, "member_runs": 0}
        record["reason"] = "no identified direction along which the fit stopped short"
        write_json(out, {**before, "polish": record})
        return {**before, "polish": record}
    h5 = path.with_suffix(".h5")
    with h5py.File(h5) as f:
        z, theta = f["result/member_residuals"][()], f["result/theta"][()]
        step = float(f["result/uncertainty_step"][()])
    problem, spec = jfit.reopen(load_fit(path.with_suffix(".toml")), h5, log=lambda line: None)
    at_fit = problem.evaluate(theta[None])
    r = at_fit.residuals[0]
    unc = from_member_residuals(
        z, spec.space, theta, METHOD["members"], float(r @ r), step, fit_residuals=r
    )
    _, unc, _, record = jfit.polish(problem, theta, unc, at_fit, step, log=_log)
    parameters = unc.as_dict()
    for name, entry in parameters.items():
        if not entry["identified"]:
            entry["identifiability"] = before["parameters"][name]["identifiability"]
    payload = {
        **before,
        "polish": record,
        "parameters": parameters,
        "directions": unc.directions(),
        "quantile_95": unc.quantile_95,
        "quantile_dof": unc.quantile_dof,
    }
    write_json(out, payload)
    return payload


def polish_all(n: int = TWINS):
    """:func:`polished` for every designed fit of the first ``n`` twins (resumable)."""
    for k in range(n):
        path = WORK / f"twin_{k:02d}.designed.json"
        done = path.with_suffix(".polish.json").is_file()
        fit = polished(path)
        if fit is not None and not done:
            rec = fit["polish"]
            print(f"twin {k:02d}: {'polished' if rec['accepted'] else rec['reason']}", flush=True)


def report(n: int = TWINS):
    every = truths(n)
    twins, current, proof, polish = [], [], [], []
    quantiles = set()
    for k, truth in enumerate(every):
        fit = reanalysed(WORK / f"twin_{k:02d}.designed.json")
        if fit is not None:
            twins.append({"twin": k, **assess(fit, truth)})
            quantiles.add((fit["quantile_95"], fit["quantile_dof"]))
        path = WORK / f"twin_{k:02d}.designed.polish.json"
        if path.is_file():
            fit = json.loads(path.read_text())
            polish.append({"twin": k, "polish": fit["polish"], **assess(fit, truth)})
        fit = reanalysed(WORK / f"twin_{k:02d}.current.json")
        if fit is not None:
            current.append({"twin": k, **assess(fit, truth)})
        path = WORK / f"twin_{k:02d}.predicted.design.json"
        fit = WORK / f"twin_{k:02d}.designed.json"
        if path.is_file() and fit.is_file():
            pred = json.loads(path.read_text())["current"]["directions"]
            proof.append({"twin": k, **compare(pred, json.loads(fit.read_text())["directions"])})
    plan_path = WORK / "twin_00.current.design.json"
    plan = json.loads(plan_path.read_text()) if plan_path.is_file() else None

    def count(kind, twins=twins):
        hits = [e["covers"] for t in twins for e in t[kind] if "covers" in e]
        k, m = int(sum(hits)), len(hits)
        lo, hi = clopper_pearson(k, m) if m else (0.0, 1.0)
        return {"covered": k, "identified": m, "rate": k / m if m else None, "ci_95": [lo, hi]}

    flat = [
        (t["twin"], e["combination"])
        for t in twins
        for e in t["directions"]
        if "covers" in e and e["width_over_box"] >= 1.0
    ]
    directions, coefficients = count("directions"), count("coefficients")
    payload = {
        "scene": str(SCENE.relative_to(ROOT.parent)),
        "horizon_s": HORIZON,
        "method": METHOD,
        "twins_planned": n,
        "twins_done": len(twins),
        "design": None
        if plan is None
        else {k: plan[k] for k in ("chosen", "statement", "current", "information_after")},
        "series": CURRENT + (plan["chosen"] if plan else []),
        # the intervals' half-width in sigma: Student-t on M - 1 for M fresh packings
        "quantile_95": [q for q, _ in sorted(quantiles)],
        "quantile_dof": [d for _, d in sorted(quantiles)],
        "coverage_directions": directions,
        "coverage_coefficients": coefficients,
        "identified_but_flat": flat,
        # the same fits polished (``polish``: fit.polish at each fit; every twin of them)
        "polished": {
            "twins": len(polish),
            "taken": sum(t["polish"]["accepted"] for t in polish),
            "coverage_directions": count("directions", polish),
            "coverage_coefficients": count("coefficients", polish),
            "fits": polish,
        },
        "passes": bool(directions["identified"])
        and directions["ci_95"][0] <= 0.95 <= directions["ci_95"][1]
        and not flat,
        "current_fits": current,
        "design_check": proof,
        "twins": twins,
    }
    write_json(RESULT, payload)
    print(
        f"coverage: {directions['covered']} of {directions['identified']} identified directions "
        f"(95 % interval of the rate {directions['ci_95'][0]:.2f}-{directions['ci_95'][1]:.2f}), "
        f"{coefficients['covered']} of {coefficients['identified']} coefficients; "
        f"{len(twins)} of {n} twins",
        flush=True,
    )
    return payload


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "report"
    count = int(sys.argv[2]) if len(sys.argv) > 2 else TWINS
    if what == "run":
        run(count, *(int(a) for a in sys.argv[3:5]))
    elif what == "polish":
        polish_all(count)
    else:
        report(count)
