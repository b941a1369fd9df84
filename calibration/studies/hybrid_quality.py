"""The hybrid estimator against the smoothed estimator alone, at equal cost, on the seed scene.

The set-up of the gradient-quality table (gradient_quality.py): at the start theta0 of twin
experiment "a", the loss of the synthetic capture profiles of truth "a" up to each horizon h,
and its reference gradient, central differences (step 0.1 in theta) of the loss of K_REF = 8
packings. The estimators run on the first K = 4 of those packings:

- **hybrid**: forward mode cut at the trust horizon (measured here by the trust check's tangent
  run at theta0) and the smoothed estimate (sigma 0.1, 3 pairs), combined per coefficient by
  their variances over the packings, the bias guard at 2 combined standard errors
  (:class:`jdem.calibrate.estimators.Hybrid`, its defaults);
- **smoothed, equal cost**: the smoothed estimator with as many pairs as the hybrid's cost buys
  (rounded up: it never gets less; and the one with a pair less, just below the hybrid's cost),
  the same directions first;
- **smoothed, 3 pairs**: the hybrid's own smoothed part alone (cheaper).

One run to ``--run`` seconds gives every horizon up to it (the loss at h sums the residuals at
t <= h; the hybrid's weights and guard are recomputed per horizon from the stored member runs).
Costs are forward-run equivalents of one member run to ``--run`` seconds. Pieces are cached
(calibration/studies/cache), so the study resumes where it stopped. Run:

    .venv/bin/python calibration/studies/hybrid_quality.py --run 0.4 --seeds 7 8 9  # 0.05-0.4 s
    .venv/bin/python calibration/studies/hybrid_quality.py             # the full 1.2 s

It also times the forward-mode run at P = 5 (the three coefficients and two friction
coefficients), for the cost per call at P = 5.

Writes calibration/results/hybrid_quality_<run>s.json (hybrid_quality_0.4s.json,
hybrid_quality_1.2s.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
from common import ROOT, SCENE, cached, fit_dt, space, synthetic_data, write_json
from gradient_quality import FD_STEP, HORIZONS, K_REF, WIDTH, K, _compare, _times

from jdem.calibrate import estimators, trust
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.fit import scene_overrides
from jdem.calibrate.problem import Evaluation, Linearisation, Problem
from jdem.calibrate.space import Coefficient, ParameterSpace

HYBRID = estimators.Hybrid(window=None, sigma=0.1, pairs=3, seed=7)
"""The hybrid's settings; its window is the measured trust horizon. Seed 7 (the default of
``--seeds``): the directions of the gradient-quality table's smoothed estimate."""


def main(run: float, seeds):
    dt = fit_dt()
    data = synthetic_data("a", 1.2, dt)
    sp = space("a")
    theta0 = sp.theta0
    over = {"duration": run, "dt": dt, **scene_overrides(sp.as_dict(theta0))}
    scenes = member_scenes(SCENE, over, K_REF)
    ref = Problem([Experiment("seed", scenes, data.series, sp, WIDTH, horizon=run)], sp)
    prob = Problem([Experiment("seed", scenes[:K], data.series, sp, WIDTH, horizon=run)], sp)
    tag = f"hq_{run:g}s"
    unit = cached(f"{tag}_unit", lambda: {"unit_seconds": prob.measure_unit(theta0)})
    prob.unit_seconds = ref.unit_seconds = float(unit["unit_seconds"])
    prob.restore_cost_units({"unit_of": [prob.unit_seconds], "factors": []})
    ref.count_in_unit_of(prob)
    print(f"dt {dt:.4g} s, one member run to {run:g} s: {prob.unit_seconds:.1f} s", flush=True)
    p = sp.size

    def trust_piece():
        _, _, rates, horizon = trust.tangent_growth(prob.experiments[0], theta0)
        return {"trust_horizon": horizon, "growth_rate": rates}

    tr = cached(f"{tag}_trust", trust_piece)
    window = float(tr["trust_horizon"])
    hybrid = dataclasses.replace(HYBRID, window=window)
    print(f"trust horizon {window:.3g} s: the hybrid's window", flush=True)

    def reference():
        eye = np.eye(p) * FD_STEP
        ev = ref.evaluate(np.concatenate([theta0[None], theta0 + eye, theta0 - eye]))
        return {"members": ev.members[0], "cost": ev.cost, "runs": ev.runs}

    def forward():  # the forward run at theta0 (the smoothed part's centre), then the tangents
        centre = prob.evaluate(theta0[None])
        lin = prob.linearise(theta0, window)
        return {
            "members": lin.members[0],
            "jacobians": lin.member_jacobians[0],
            "cost": centre.cost + lin.cost,
            "runs": centre.runs + lin.runs,
        }

    def pairs_piece(first, last, seed):
        def compute():
            eps = _directions(last, p, seed)[first:last]
            step = hybrid.sigma * eps
            ev = prob.evaluate(np.concatenate([theta0 + step, theta0 - step]))
            return {"members": ev.members[0], "cost": ev.cost, "runs": ev.runs}

        return compute

    pieces = {}
    for name, fn, key in [
        ("reference", reference, f"{tag}_reference"),
        ("forward", forward, f"{tag}_forward_w{window:g}"),
    ]:
        print(f"piece {name} ...", flush=True)
        pieces[name] = cached(key, fn)
        print(f"  done: cost {float(pieces[name]['cost']):.1f}", flush=True)
    # the equal-cost smoothed estimate: (2 m + 1) K >= the hybrid's cost
    hybrid_cost = float(pieces["forward"]["cost"]) + 2 * hybrid.pairs * K
    m_eq = max(hybrid.pairs, math.ceil((hybrid_cost / K - 1) / 2))
    by_seed = {}
    for seed in seeds:  # the smoothing directions: the pairs of the hybrid, then the extra ones
        print(f"piece pairs 1..{m_eq}, directions seed {seed} ...", flush=True)
        pairs = cached(f"{tag}_pairs_{m_eq}_s{seed}", pairs_piece(0, m_eq, seed))
        by_seed[seed] = compare(prob, pieces, pairs, dataclasses.replace(hybrid, seed=seed), m_eq)
    print("piece tangent factor at P = 5 ...", flush=True)
    p5 = cached(
        f"{tag}_p5_w{window:g}", lambda: tangent_factor_p5(prob, scenes[:K], data, run, window)
    )
    report(prob, pieces, by_seed, hybrid, m_eq, tr, run, p5)


P5 = {"contact.gravel-gravel.mu": (0.2, 1.0, 0.5), "contact.gravel-wall.mu": (0.15, 1.0, 0.4)}
"""The two coefficients added to the three of the twin for the cost at P = 5 (the scene's
values as starts)."""


def tangent_factor_p5(prob, scenes, data, run, window):
    """The forward-mode run's cost per member in forward runs at P = 5, the hybrid's window."""
    sp3 = prob.space
    extra = tuple(Coefficient(n, lo, hi, v) for n, (lo, hi, v) in P5.items())
    sp5 = ParameterSpace(sp3.coefficients + extra)
    exp = Experiment("seed", scenes, data.series, sp5, WIDTH, horizon=run)
    five = Problem([exp], sp5)
    five.restore_cost_units({"unit_of": [prob.unit_seconds], "factors": []})
    five.evaluate(sp5.theta0[None])  # compiles and sizes the lists; not counted
    lin = five.linearise(sp5.theta0, window)
    return {"factor": lin.cost / exp.members, "cost": lin.cost, "runs": lin.runs}


def _directions(pairs, p, seed):
    """The smoothed directions of iteration 0: those of :class:`Smoothed` with ``seed`` (the
    first pairs of a longer set are the shorter set)."""
    return estimators.orthogonal_directions(pairs, p, np.random.default_rng([seed, 0]))


def _loss(exp, members, mask):
    r = exp.residuals(members) * mask
    return 0.5 * float(r @ r), r


def compare(prob, pieces, pairs, hybrid, m_eq):
    """Per horizon: cosine and magnitude ratio of the hybrid, the smoothed estimates at the
    hybrid's pairs, just below and at or above its cost, and its windowed part."""
    exp = prob.experiments[0]
    p = exp.space.size
    times = np.concatenate([_times(s) for s in exp.series.values()])
    ref = pieces["reference"]["members"]  # (2P + 1, K_REF, R)
    fwd, both = pieces["forward"], pairs["members"]  # both: (2 m_eq, K, R), + then -
    eps_all = _directions(m_eq, p, hybrid.seed)
    cost_h = float(fwd["cost"]) + 2 * hybrid.pairs * K
    m_below = max(hybrid.pairs, m_eq - 1)  # the largest smoothed estimate below the hybrid's cost
    variants = sorted({hybrid.pairs, m_below, m_eq})
    rows = []
    for h in [h for h in HORIZONS if h <= exp.horizon + 1e-9]:
        mask = (times <= h + 1e-9).astype(float)
        loss = np.array([_loss(exp, m, mask)[0] for m in ref])
        g_ref = (loss[1 : 1 + p] - loss[1 + p :]) / (2 * FD_STEP)
        r0 = _loss(exp, fwd["members"], mask)[1]
        lin = Linearisation(r0, None, None, [fwd["jacobians"]], [fwd["members"]], "", 0, 0, 0)
        g1, _ = estimators.first_order_terms(prob, lin)
        est = {}
        for m in variants:  # its centre run: one forward run of K packings
            sub = np.concatenate([both[:m], both[m_eq : m_eq + m]])
            res = np.stack([_loss(exp, s, mask)[1] for s in sub])
            ev = Evaluation(res, [sub], [""] * len(sub), 0.0, 0, 0.0)
            g0, _ = estimators.smoothed_terms(prob, ev, eps_all[:m], hybrid.sigma)
            est[f"smoothed-m{m}"] = _compare(g0.mean(0), g_ref, float((2 * m + 1) * K))
            if m == hybrid.pairs:
                alpha, biased = estimators.hybrid_weights(g1, g0, hybrid.bias_threshold)
                g = alpha * g1.mean(0) + (1 - alpha) * g0.mean(0)
                est["hybrid"] = _compare(g, g_ref, cost_h)
                est["hybrid"].update(alpha=alpha.tolist(), bias_guard=biased.tolist())
        est[f"windowed-{hybrid.window:.3g}s"] = _compare(g1.mean(0), g_ref, float(fwd["cost"]))
        cos = {k: v["cosine"] for k, v in est.items()}
        rows.append(
            {
                "horizon": h,
                "rows": int(mask.sum()),
                "reference": g_ref.tolist(),
                "estimators": est,
                "hybrid_higher_cosine_than_equal_cost": cos["hybrid"] > cos[f"smoothed-m{m_eq}"],
                "hybrid_higher_cosine_than_below_cost": cos["hybrid"] > cos[f"smoothed-m{m_below}"],
            }
        )
        print(
            f"seed {hybrid.seed}, horizon {h:.2f} s: "
            + ", ".join(
                f"{k} {v['cosine']:+.3f}/{v['magnitude_ratio']:.3g}" for k, v in est.items()
            ),
            flush=True,
        )
    return {
        "below_cost_pairs": m_below,
        "hybrid_higher_cosine_on": [
            sum(r[f"hybrid_higher_cosine_than_{c}_cost"] for r in rows) for c in ("equal", "below")
        ],
        "of_horizons": len(rows),
        "costs": {
            "hybrid": cost_h,
            "hybrid_forward_part": float(fwd["cost"]),
            **{f"smoothed-m{m}": float((2 * m + 1) * K) for m in variants},
        },
        "horizons": rows,
    }


def report(prob, pieces, by_seed, hybrid, m_eq, tr, run, p5):
    exp = prob.experiments[0]
    fwd = pieces["forward"]
    payload = {
        "what": "cosine and magnitude ratio to central differences (step "
        f"{FD_STEP} in theta) of the loss of {K_REF} packings, at theta0 of twin a, of the "
        f"hybrid estimator and of the smoothed estimator alone at equal cost, on {K} packings; "
        "by_seed: one comparison per seed of the smoothing directions",
        "run": run,
        "theta0": exp.space.as_dict(exp.space.theta0),
        "members": K,
        "reference_members": K_REF,
        "trust_horizon": float(tr["trust_horizon"]),
        "growth_rate": np.asarray(tr["growth_rate"]).tolist(),
        "hybrid": {
            "window": hybrid.window,
            "sigma": hybrid.sigma,
            "pairs": hybrid.pairs,
            "bias_threshold": hybrid.bias_threshold,
        },
        "costs_note": f"forward-run equivalents: one member's forward run to {run:g} s is 1; "
        "the hybrid's forward part is a forward run at theta0 (K runs, also the smoothed "
        "part's centre) and the forward-mode run (K member runs x its measured factor); the "
        "equal-cost smoothed estimate gets pairs until (2 pairs + 1) K reaches the hybrid's "
        "cost (equal_cost_pairs), the one with a pair less stays below it (below_cost_pairs); "
        "the trust check's tangent run (one member, once per fit) is not charged",
        "equal_cost_pairs": m_eq,
        "reference_cost": float(pieces["reference"]["cost"]),
        "cost_at_p5": cost_at_p5(float(p5["factor"]), (float(fwd["cost"]) - K) / K),
        "unit_seconds": prob.unit_seconds,
        "by_seed": {str(k): v for k, v in by_seed.items()},
    }
    write_json(ROOT / "results" / f"hybrid_quality_{run:g}s.json", payload)


def cost_at_p5(f5, f3):
    """Per-call costs at P = 5 in forward runs per packing (multiply by K), pairs = P."""
    return {
        "tangent_factor_p5": f5,
        "tangent_factor_p3": f3,
        "hybrid": f5 + 2 * 5 + 1,
        "hybrid_after_an_accepted_trial": f5 + 2 * 5,
        "smoothed": 2 * 5 + 1,
        "forward_windowed": f5 + 1,
        "cma_es_generation": 4 + math.floor(3 * math.log(5)),
        "note": "per packing; the hybrid's forward run at theta is its smoothed part's centre "
        "(shared), and is free after a Levenberg-Marquardt trial accepted at theta",
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=float, default=1.2, help="run length [s] (<= 1.2)")
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=[HYBRID.seed], help="smoothing-direction seeds"
    )
    args = parser.parse_args()
    main(args.run, args.seeds)
