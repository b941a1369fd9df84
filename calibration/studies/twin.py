"""Twin experiments on the seed scene: the gradient path against CMA-ES (docs/VALIDATION.md, §4).

For a truth (a, b, c of common.TRUTHS) and a horizon, synthetic capture profiles (a packing no
fit uses, noise at the level of the packing-to-packing spread: common.synthetic_data) are fitted
from a start 2-3 x off, once per method, each as an ordinary ``jdem calibrate`` fit: the fit
specifications are written to calibration/fits/twin_<truth>_<horizon>s_<method>.toml and their
fit files to calibration/results/, so every fit is resumable (``--resume``) and the study
continues where it stopped. Then ``report`` reads the histories: the error of each coefficient
(|log(value / truth)|) against the forward-run equivalents spent, the final error, and whether
the reported 95 % interval covers the truth. Run:

    .venv/bin/python calibration/studies/twin.py a 0.4 smoothed-lm cma-es
    .venv/bin/python calibration/studies/twin.py report
    .venv/bin/python calibration/studies/twin.py reanalyse twin_b_0.4s_smoothed-lm   # no run
    .venv/bin/python calibration/studies/twin.py fresh twin_b_0.4s_smoothed-lm   # the truth's runs
    .venv/bin/python calibration/studies/twin.py spread twin_a_1.2s_smoothed-lm   # round-off

``report`` also compares every assessed fit with the truth on the fresh packings of its
uncertainty (:func:`fresh_comparison`; the truth's runs are cached in studies/cache).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import h5py
import numpy as np
from common import (
    BOUNDS,
    ROOT,
    SCENE,
    STARTS,
    TRUTHS,
    cached,
    data_path,
    fit_dt,
    synthetic_data,
    write_json,
)

MEMBERS = 2
METHODS = {
    "smoothed-lm": {
        "estimator": "smoothed",
        "optimizer": "levenberg-marquardt",
        "sigma": 0.1,
        "budget": 120.0,
    },
    "smoothed-lm-trials": {
        "estimator": "smoothed",
        "optimizer": "levenberg-marquardt",
        "sigma": 0.1,
        "smoothed_trials": True,
        "budget": 120.0,
    },
    "smoothed-lm-broyden": {
        "estimator": "smoothed",
        "optimizer": "levenberg-marquardt",
        "sigma": 0.1,
        "broyden": True,
        "budget": 120.0,
    },
    "windowed-lm": {
        "estimator": "forward",
        "window": 0.05,
        "optimizer": "levenberg-marquardt",
        "budget": 120.0,
    },
    "cma-es": {"optimizer": "cma-es", "sigma0": 1.0, "budget": 180.0},
}
"""The methods compared; budgets in forward-run equivalents (CMA-ES: 180, the gradient path
must reach CMA-ES's final accuracy within a third of it)."""


UNCERTAINTY = {"uncertainty": "ensemble", "uncertainty_members": 16, "uncertainty_step": 0.3}
"""The uncertainty of every fit: the sandwich covariance on 16 fresh packings (the Gauss-Newton
sigma of the fit's own 2 packings covered the truth in 1 of 18 cases; on 8, the information of the
best direction had not settled). A fit assessed otherwise is re-assessed, reusing the members its
file holds."""


def spec_text(truth: str, horizon: float, method: str, data: Path) -> str:
    m = {"members": MEMBERS, "width": 1e-3, "seed": 1, **METHODS[method], **UNCERTAINTY}
    lines = [f'title = "twin {truth}, {horizon:g} s, {method}"', "", "[parameters]"]
    for name, (lo, hi) in BOUNDS.items():
        lines.append(
            f'"{name}" = {{ lower = {lo!r}, upper = {hi!r}, start = {STARTS[truth][name]!r} }}'
        )
    lines += ["", "[method]"]
    for key, value in m.items():
        lines.append(f"{key} = {json.dumps(value)}")
    lines += [
        "",
        "[[experiments]]",
        'name = "seed"',
        f'scene = "{SCENE}"',
        f'data = "../data/{data.name}"',
        f"horizon = {horizon!r}",
        f"set = {{ duration = {horizon!r} }}",
        "",
    ]
    return "\n".join(lines)


def paths(truth, horizon, method):
    stem = f"twin_{truth}_{horizon:g}s_{method}"
    return ROOT / "fits" / f"{stem}.toml", ROOT / "results" / f"{stem}.h5"


def run(truth: str, horizon: float, methods):
    from jdem.calibrate.fit import run_fit
    from jdem.calibrate.spec import load_fit

    length = 1.2 if truth == "a" else horizon  # truth a: one 1.2 s data set for every horizon
    synthetic_data(truth, length, fit_dt())
    data_file = data_path(truth, length)
    for method in methods:
        spec_path, out = paths(truth, horizon, method)
        spec_path.write_text(spec_text(truth, horizon, method, data_file))
        resume = out.is_file()
        if resume:
            with h5py.File(out) as f:
                # an interrupted re-estimate of the uncertainty continues as one
                complete = f.attrs.get("status") in (
                    "complete",
                    "interrupted; continue with --report",
                )
            result = out.with_suffix(".json")
            done = json.loads(result.read_text()) if result.is_file() else {}
            assessed = {k: done.get("method", {}).get(k) for k in UNCERTAINTY}
            if complete and assessed == UNCERTAINTY:
                print(f"{out.name}: complete", flush=True)
                continue
            if complete:  # assessed otherwise (or not yet): re-estimate the uncertainty only
                print(f"{out.name}: complete; re-estimating its uncertainty", flush=True)
                run_fit(load_fit(spec_path), out, report_only=True, log=_log)
                continue
        print(f"fit {spec_path.name} (resume={resume}) ...", flush=True)
        run_fit(load_fit(spec_path), out, resume=resume, log=_log)


def _log(line):
    print(line, flush=True)


def curves(out: Path, truth: dict):
    """(cost, |log error| per coefficient) after every iteration of a fit file (cost: counted
    forward-run equivalents, docs/CALIBRATION.md "Estimators")."""
    with h5py.File(out) as f:
        names = json.loads(f.attrs["names"])
        cost = f["history/cost"][()]
        values = f["history/values"][()]
        iteration = f["history/iteration"][()]
        spec = f.attrs["spec"]
    true = np.asarray([truth[n] for n in names])[None]
    if int(iteration[0]) != 0:  # a fit file from before iteration 0 was logged: the start
        from jdem.calibrate.spec import parse_fit

        start = np.asarray([[c.start for c in parse_fit(spec).space.coefficients]])
        values, cost = np.concatenate([start, values]), np.concatenate([[0.0], cost])
    err = np.abs(np.log(values / true))
    return names, cost, err


def loss_at_truth(spec_path: Path, truth: dict, shift: float = 0.0) -> float:
    """The fit's own loss (its packings, data and sigma) at the true coefficients: below the
    fitted loss, the optimiser stopped short; above it, the data prefer a wrong value (the
    coefficients are not identified by these data at this ensemble size). ``shift`` moves every
    theta (the box's logit coordinate) by that much: :func:`loss_spread`."""
    from jdem.calibrate.fit import build_problem
    from jdem.calibrate.spec import load_fit

    def compute():
        spec = load_fit(spec_path)
        problem, _ = build_problem(spec, log=lambda s: None)
        theta = spec.space.theta([truth[n] for n in spec.space.names]) + shift
        return {"loss": float(problem.evaluate(theta[None]).loss[0])}

    name = f"truth_loss_{spec_path.stem}" + (f"_shift{shift:g}" if shift else "")
    return float(cached(name, compute)["loss"])


SHIFTS = (0.0, 1e-6, -1e-6, 1e-5)
"""The theta shifts of :func:`loss_spread`: relative changes of the coefficients below 1e-5."""


def loss_spread(stem: str) -> dict:
    """The loss at the truth on a fit's own packings, and at the truth moved by each of
    :data:`SHIFTS` in theta: how much of a loss on one realisation is the chaos's. Cached."""
    spec_path = ROOT / "fits" / f"{stem}.toml"
    truth = TRUTHS[stem.split("_")[1]]
    return {shift: loss_at_truth(spec_path, truth, shift) for shift in SHIFTS}


FRESH_CHUNK = 4
"""Fresh packings per batch (and per cached file) of :func:`truth_on_fresh`."""


def truth_on_fresh(spec_path: Path, truth: dict, members: int) -> np.ndarray:
    """Each fresh packing's residuals (M, R) at the true coefficients, on the packings the fit's
    ensemble uncertainty ran at the fit (those after the fit's own K), 4 at a time, each chunk
    cached (the same for every method of a truth and horizon: same data, same packings)."""
    from jdem.calibrate import uncertainty
    from jdem.calibrate.fit import build_problem
    from jdem.calibrate.spec import load_fit

    spec = load_fit(spec_path)
    k = spec.method["members"]
    theta = spec.space.theta([truth[n] for n in spec.space.names])
    key = spec_path.stem.rsplit("_", 1)[0]  # twin_<truth>_<horizon>s
    chunks = []
    for first in range(k, k + members, FRESH_CHUNK):
        size = min(FRESH_CHUNK, k + members - first)

        def compute(first=first, size=size):
            problem, _ = build_problem(spec, log=lambda s: None, members=size, first=first)
            ev = problem.evaluate(theta[None])
            if ev.failed[0]:
                raise RuntimeError(f"{key}: the truth failed on packings {first}+: {ev.failed[0]}")
            alone = [uncertainty.member_alone(problem, ev.members, 0, j) for j in range(size)]
            return {"residuals": np.asarray(alone)}

        chunks.append(cached(f"truth_fresh_{key}_{first}_{size}", compute)["residuals"])
        print(f"{key}: the truth on fresh packings {first}-{first + size - 1}", flush=True)
    return np.concatenate(chunks)


def fresh_comparison(out: Path, spec_path: Path, truth: dict) -> dict | None:
    """The fit against the truth on the fresh packings of its ensemble uncertainty: the loss of
    K-member ensembles (the fit's K, over the M // K disjoint groups of the M packings, paired:
    the same packings for both), and of all M together. A fit whose own loss beat the truth's
    but whose fresh loss does not has matched its own packings' realisation, not the data; a
    fit that beats the truth on fresh packings too is preferred by the data themselves."""
    from jdem.calibrate.spec import parse_fit

    with h5py.File(out) as f:
        if "result/member_residuals" not in f:
            return None
        fit = f["result/member_residuals"][0]  # (M, R) at the fit
        k = parse_fit(f.attrs["spec"]).method["members"]
    m = fit.shape[0]
    true = truth_on_fresh(spec_path, truth, m)
    groups = m // k

    def losses(r):
        mean = r[: groups * k].reshape(groups, k, -1).mean(1)
        return 0.5 * np.sum(mean**2, 1)

    lf, lt = losses(fit), losses(true)
    diff = lf - lt
    return {
        "members": m,
        "group": k,
        "loss_fit": float(lf.mean()),
        "loss_truth": float(lt.mean()),
        "difference": float(diff.mean()),
        "difference_se": float(diff.std(ddof=1) / np.sqrt(groups)),
        "loss_fit_all": float(0.5 * np.sum(fit.mean(0) ** 2)),
        "loss_truth_all": float(0.5 * np.sum(true.mean(0) ** 2)),
    }


def direction_coverage(result: dict) -> list[dict]:
    """Each identified direction of a fit's JSON (``directions``, psi = log value): its sigma and
    information (± SE), the error of the fit along it, and whether that lies within its 95 %
    interval, the fit's ``quantile_95`` x sigma (a fit written before it: 1.96; flat ones are
    left out)."""
    half, out = result.get("quantile_95", 1.96), []
    for d in result.get("directions", []):
        if d["sigma_log"] is None:
            continue
        along = sum(c * result["error_log"][n] for n, c in d["combination"].items())
        out.append(
            {
                "combination": d["combination"],
                "sigma_log": d["sigma_log"],
                "information": d["information"],
                "information_se": d.get("information_se"),
                "error_along": along,
                "covered_95": bool(abs(along) <= half * d["sigma_log"]),
            }
        )
    return out


def reanalyse(stem: str):
    """Re-analyse fit ``stem``'s stored fresh-member residuals (no run:
    ``uncertainty.from_member_residuals``) on its first 4, 8, ... members: information and sigma
    per direction (± its jackknife SE over the packings), and the error along it where the
    truth is known. How the answer moves with the members says whether their number suffices."""
    from jdem.calibrate import uncertainty
    from jdem.calibrate.spec import load_fit

    spec = load_fit(ROOT / "fits" / f"{stem}.toml")
    with h5py.File(ROOT / "results" / f"{stem}.h5") as f:
        z, theta = f["result/member_residuals"][()], f["result/theta"][()]
        chi2 = float(f["result/chi2"][()])
    error = json.loads((ROOT / "results" / f"{stem}.json").read_text()).get("error_log")
    m = spec.method
    for members in range(4, z.shape[1] + 1, 4):
        unc = uncertainty.from_member_residuals(
            z[:, :members], spec.space, theta, m["members"], chi2, m["uncertainty_step"]
        )
        parts = []
        for d in unc.directions():
            se, sigma = d.get("information_se") or np.nan, d["sigma_log"] or np.nan
            text = f"info {d['information']:.3g} ± {se:.2g} sigma {sigma:.3g}"
            if error and d["sigma_log"]:
                along = sum(c * error[k] for k, c in d["combination"].items())
                text += f" off {along / d['sigma_log']:+.1f} sigma"
            parts.append(text)
        print(f"{stem}: {members} members: {'; '.join(parts)}", flush=True)


def report():
    rows = []
    for spec_path in sorted((ROOT / "fits").glob("twin_*.toml")):
        stem = spec_path.stem
        _, truth, horizon, method = stem.split("_", 3)
        out = ROOT / "results" / f"{stem}.h5"
        if not out.is_file():
            continue
        with h5py.File(out) as f:
            if "history/iteration" not in f:
                print(f"{out.name}: no iteration yet", flush=True)
                continue
        names, cost, err = curves(out, TRUTHS[truth])
        result = out.with_suffix(".json")
        final = json.loads(result.read_text()) if result.is_file() else None
        rows.append(
            {
                "truth": truth,
                "horizon": float(horizon[:-1]),
                "method": method,
                "names": names,
                "cost": cost.tolist(),
                "error_log": err.tolist(),
                "max_error_final": float(err[-1].max()),
                "complete": final is not None,
                "loss_final": final["loss"] if final else None,
                "loss_at_truth": loss_at_truth(spec_path, TRUTHS[truth]) if final else None,
                "fresh": fresh_comparison(out, spec_path, TRUTHS[truth]) if final else None,
                "covered_95": final.get("covered_95") if final else None,
                "directions": direction_coverage(final) if final else None,
                "identifiability": {n: p["identifiability"] for n, p in final["parameters"].items()}
                if final
                else None,
            }
        )
    summary = []
    for key in sorted({(r["truth"], r["horizon"]) for r in rows}):
        group = {r["method"]: r for r in rows if (r["truth"], r["horizon"]) == key}
        cma = group.get("cma-es")
        for method, r in group.items():
            entry = {
                "truth": key[0],
                "horizon": key[1],
                "method": method,
                "final_max_error_log": r["max_error_final"],
                "cost": r["cost"][-1],
                "covered_95": r["covered_95"],
                "loss_final": r["loss_final"],
                "loss_at_truth": r["loss_at_truth"],
            }
            if cma and method != "cma-es":
                target = cma["max_error_final"]
                reach = [
                    c for c, e in zip(r["cost"], r["error_log"], strict=True) if max(e) <= target
                ]
                entry["cost_to_cma_accuracy"] = reach[0] if reach else None
                entry["cma_cost"] = cma["cost"][-1]
                entry["within_a_third"] = bool(reach and reach[0] <= cma["cost"][-1] / 3)
            summary.append(entry)
    write_json(ROOT / "results" / "twin_experiments.json", {"fits": rows, "summary": summary})
    figure(rows)
    for s in summary:
        print(s)
    for r in rows:
        if r["fresh"]:
            f = r["fresh"]
            print(
                f"twin {r['truth']} {r['horizon']:g} s {r['method']}: on {f['members']} fresh "
                f"packings, {f['group']}-member loss at the fit {f['loss_fit']:.1f}, at the truth "
                f"{f['loss_truth']:.1f} (fit - truth {f['difference']:+.1f} ± "
                f"{f['difference_se']:.1f}); all {f['members']}: {f['loss_fit_all']:.1f} against "
                f"{f['loss_truth_all']:.1f}"
            )
    covered = [d["covered_95"] for r in rows for d in r["directions"] or []]
    print(f"identified directions covering the truth at 95 %: {sum(covered)} of {len(covered)}")


def figure(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted({(r["truth"], r["horizon"]) for r in rows})
    if not groups:
        return
    fig, axes = plt.subplots(1, len(groups), figsize=(4.5 * len(groups), 3.4), squeeze=False)
    for ax, key in zip(axes[0], groups, strict=True):
        for r in rows:
            if (r["truth"], r["horizon"]) != key:
                continue
            err = np.asarray(r["error_log"])
            ax.semilogy(r["cost"], err.max(1), "o-", ms=3, label=r["method"])
        ax.set_title(f"twin {key[0]}, {key[1]:g} s", fontsize=9)
        ax.set_xlabel("forward-run equivalents (counted)")
        ax.set_ylabel("max |log(value / truth)|")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ROOT.parent / "docs" / "images" / "twin_experiments.png", dpi=110)


if __name__ == "__main__":
    if sys.argv[1] == "report":
        report()
    elif sys.argv[1] == "reanalyse":
        reanalyse(sys.argv[2])
    elif sys.argv[1] == "spread":  # the truth's loss under shifts of 1e-6 (runs, cached)
        for stem in sys.argv[2:]:
            print(stem, loss_spread(stem), flush=True)
    elif sys.argv[1] == "fresh":  # the truth on each fit's fresh packings (runs, cached)
        for stem in sys.argv[2:]:
            spec_path, out = ROOT / "fits" / f"{stem}.toml", ROOT / "results" / f"{stem}.h5"
            print(stem, fresh_comparison(out, spec_path, TRUTHS[stem.split("_")[1]]), flush=True)
    else:
        from jdem import compile_cache

        compile_cache.enable()  # a rerun or the next method loads the compiled rollouts
        run(sys.argv[1], float(sys.argv[2]), sys.argv[3:] or list(METHODS))
