"""Gradient quality against horizon on the seed scene (docs/VALIDATION.md, §3).

At the start theta0 of twin experiment "a", for the loss of the synthetic capture profiles of
truth "a" restricted to t <= horizon (0.05 ... 1.2 s), the gradient of every estimator is
compared with a reference: central differences (step 0.1 in theta, i.e. 6-17 % in the
coefficients) of the loss of a larger ensemble (K_REF packings). One run of each estimator to
1.2 s gives every horizon at once (the loss at horizon h sums the residuals at t <= h; forward
mode gives d(residual at t)/dtheta for every t). Pieces are cached (calibration/studies/cache),
so the study resumes where it stopped. Run:

    .venv/bin/python calibration/studies/gradient_quality.py

Writes calibration/results/gradient_quality.json and docs/images/gradient_quality.png.
"""

from __future__ import annotations

import sys

import numpy as np
from common import ROOT, SCENE, cached, fit_dt, space, synthetic_data, write_json

from jdem.calibrate import estimators
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.fit import scene_overrides
from jdem.calibrate.problem import Problem

HORIZONS = [0.05, 0.1, 0.2, 0.4, 0.8, 1.2]
K, K_REF = 4, 8
FD_STEP = 0.1
WINDOWS = [0.05, 0.1]
FULL_HORIZON = 0.4
"""The full (uncut) forward-mode derivative is run over 0.4 s only: it has exploded by 0.2 s
(docs/VALIDATION.md, §3); its longer horizons are reported as not computed."""
SMOOTH = estimators.Smoothed(sigma=0.1, pairs=3, seed=7)
WIDTH = 1e-3


def main(pieces=None):
    dt = fit_dt()
    data = synthetic_data("a", 1.2, dt)
    sp = space("a")
    theta0 = sp.theta0
    over = {"duration": 1.2, "dt": dt, **scene_overrides(sp.as_dict(theta0))}
    scenes = member_scenes(SCENE, over, K_REF)
    ref = Problem([Experiment("seed", scenes, data.series, sp, WIDTH)], sp)
    prob = Problem([Experiment("seed", scenes[:K], data.series, sp, WIDTH)], sp)
    short = Problem(
        [Experiment("seed", scenes[:K], data.series, sp, WIDTH, horizon=FULL_HORIZON)], sp
    )
    unit = cached("gq_unit", lambda: {"unit_seconds": prob.measure_unit(theta0)})
    prob.unit_seconds = ref.unit_seconds = float(unit["unit_seconds"])
    short.unit_seconds = prob.unit_seconds  # the unit stays one member's full 1.2 s run
    print(f"dt {dt:.4g} s, one member run {prob.unit_seconds:.1f} s", flush=True)
    p = sp.size

    def reference():
        eye = np.eye(p) * FD_STEP
        ev = ref.evaluate(np.concatenate([theta0[None], theta0 + eye, theta0 - eye]))
        return {"members": ev.members[0], "cost": ref.cost(ev.seconds), "runs": ev.runs}

    def forward(window, problem=prob):
        def compute():
            lin = problem.linearise(theta0, window)
            return {
                "members": lin.members[0],
                "jacobians": lin.member_jacobians[0],
                "cost": prob.cost(lin.seconds),
                "runs": lin.runs,
            }

        return compute

    def smoothed():
        rng = np.random.default_rng([SMOOTH.seed, 0])
        eps = estimators.orthogonal_directions(SMOOTH.pairs, p, rng)
        step = SMOOTH.sigma * eps
        ev = prob.evaluate(np.concatenate([theta0[None], theta0 + step, theta0 - step]))
        cost = prob.cost(ev.seconds)
        return {"members": ev.members[0], "eps": eps, "cost": cost, "runs": ev.runs}

    todo = [("gq_reference", reference), ("gq_smoothed", smoothed)]
    todo += [(f"gq_forward_{w}", forward(w)) for w in WINDOWS]
    todo += [("gq_forward_None", forward(None, short))]
    results = {}
    for name, fn in todo:
        if pieces and name not in pieces:
            continue
        print(f"piece {name} ...", flush=True)
        results[name] = cached(name, fn)
        cost = float(results[name]["cost"])
        print(f"  done: cost {cost:.1f} forward-run equivalents", flush=True)
    report(prob.experiments[0], results, sp)


def _prefix_rows(exp, size):
    """Rows of the full experiment held by a piece run over a shorter horizon (size rows):
    each series keeps its first points. None when they cannot be matched."""
    if size == exp.size:
        return np.arange(exp.size)
    times = {sid: _times(s) for sid, s in exp.series.items()}
    rows = []
    for sid, t in times.items():
        cut = exp.target.slices[sid]
        n = int(np.sum(t <= FULL_HORIZON + 1e-9))
        rows.extend(range(cut.start, cut.start + n))
    return np.asarray(rows) if len(rows) == size else None


def _times(s):
    return np.full(len(s.value), s.time) if s.coordinate_name == "x" else s.coordinate


def _losses(exp, members, mask):
    """Loss 0.5 |r|^2 over the residual rows in ``mask`` for each candidate (B, K, R)."""
    r = (members.mean(1) - exp.target.value) / exp.target.sigma
    return 0.5 * np.sum(r[:, mask] ** 2, axis=1), r


def report(exp, results, sp):
    times = np.concatenate([_times(s) for s in exp.series.values()])
    p = sp.size
    rows = []
    ref = results.get("gq_reference")
    for h in HORIZONS:
        mask = times <= h + 1e-9
        row = {"horizon": h, "rows": int(mask.sum())}
        if ref is not None:
            loss, _ = _losses(exp, ref["members"], mask)
            g_ref = (loss[1 : 1 + p] - loss[1 + p :]) / (2 * FD_STEP)
            small, _ = _losses(exp, ref["members"][:, :K], mask)
            g_k = (small[1 : 1 + p] - small[1 + p :]) / (2 * FD_STEP)
            row["reference"] = g_ref.tolist()
            cost = float(ref["cost"]) * K / K_REF
            row["estimators"] = {"differences-K4": _compare(g_k, g_ref, cost)}
        else:
            g_ref = None
            row["estimators"] = {}
        for name, res in results.items():
            if name.startswith("gq_forward"):
                rows_of = _prefix_rows(exp, res["members"].shape[-1])
                if rows_of is None or not np.all(np.isin(np.nonzero(mask)[0], rows_of)):
                    continue  # a horizon beyond this piece's run
                keep = np.isin(rows_of, np.nonzero(mask)[0])
                members = np.zeros((1, K, exp.size))
                members[..., rows_of] = res["members"][None]
                _, r = _losses(exp, members, mask)
                jac = np.zeros((exp.size, p))
                jac[rows_of] = res["jacobians"].mean(0)
                jac /= exp.target.sigma[:, None]
                g = jac[rows_of[keep]].T @ r[0, rows_of[keep]]
                window = name.split("_")[-1]
                label = "full-forward" if window == "None" else f"windowed-{window}s"
                row["estimators"][label] = _compare(g, g_ref, float(res["cost"]))
            if name == "gq_smoothed":
                g = _smoothed_gradient(exp, res, mask)
                row["estimators"]["smoothed"] = _compare(g, g_ref, float(res["cost"]))
        rows.append(row)
        cosines = {k: v["cosine"] for k, v in row["estimators"].items()}
        print(f"horizon {h:.2f} s: cosines {cosines}", flush=True)
    payload = {
        "what": "cosine and magnitude ratio of each estimator's gradient to central differences "
        f"(step {FD_STEP} in theta) of the loss of {K_REF} packings, at theta0 of twin a",
        "theta0": sp.as_dict(sp.theta0),
        "members": K,
        "reference_members": K_REF,
        "costs_note": "cost: forward-run equivalents of one call over the full 1.2 s; a call "
        "over horizon h costs about h / 1.2 of it",
        "costs": {name: float(res["cost"]) for name, res in results.items()},
        "horizons": rows,
    }
    write_json(ROOT / "results" / "gradient_quality.json", payload)
    figure(rows)


def _smoothed_gradient(exp, res, mask):
    loss, _ = _losses(exp, res["members"], mask)
    m = SMOOTH.pairs
    return (loss[1 : 1 + m] - loss[1 + m :]) @ res["eps"] / (2 * SMOOTH.sigma * m)


def _compare(g, g_ref, cost):
    g = np.asarray(g, float)
    out = {"gradient": g.tolist(), "cost": cost, "finite": bool(np.all(np.isfinite(g)))}
    if g_ref is None or not out["finite"]:
        out.update(cosine=None, magnitude_ratio=None)
        return out
    out["cosine"] = float(g @ g_ref / (np.linalg.norm(g) * np.linalg.norm(g_ref) + 1e-300))
    out["magnitude_ratio"] = float(np.linalg.norm(g) / (np.linalg.norm(g_ref) + 1e-300))
    return out


def figure(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({k for r in rows for k in r["estimators"]})
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    for name in names:
        ok = [r for r in rows if r["estimators"].get(name, {}).get("cosine") is not None]
        h = [r["horizon"] for r in ok]
        c = [r["estimators"][name]["cosine"] for r in ok]
        m = [r["estimators"][name]["magnitude_ratio"] for r in ok]
        ax1.plot(h, c, "o-", label=name)
        ax2.loglog(h, m, "o-", label=name)
    ax1.set_xscale("log")
    ax1.set_xlabel("horizon [s]")
    ax1.set_ylabel("cosine to the reference")
    ax1.axhline(0, color="k", lw=0.5)
    ax2.set_xlabel("horizon [s]")
    ax2.set_ylabel("|g| / |g_ref|")
    ax2.axhline(1, color="k", lw=0.5)
    ax1.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ROOT.parent / "docs" / "images" / "gradient_quality.png", dpi=110)


if __name__ == "__main__":
    main(sys.argv[1:] or None)
