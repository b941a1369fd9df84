"""benchmarks/peers.py end to end on a tiny twin: the 40-particle column (float64), water.eta_w
and water.s_E, 24 member runs per method: GrainLearning's iterative Bayesian filter driving
``jdem calibrate --evaluate`` from its own environment, CMA-ES and Levenberg-Marquardt.

Runs only where the GrainLearning environment exists (``python benchmarks/peers.py --setup``
makes it: a venv and ``pip install grainlearning``); about a minute."""

import json
import math
import sys
from pathlib import Path

import pytest
from helpers.columns import COLUMN

from jdem import cli

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import peers  # noqa: E402

try:
    peers.env_python(make=False)
    READY = True
except SystemExit:
    READY = False

FIT = """
title = "column twin: eta_w and s_E"
[parameters]
"water.eta_w" = { lower = 100.0, upper = 3000.0, start = 800.0 }
"water.s_E" = { lower = 1e-4, upper = 1e-2, start = 1e-3 }
[method]
members = 2
uncertainty = "gauss-newton"
[[experiments]]
name = "column"
scene = "column.toml"
data = "column.h5"
"""
TRUTH = {"water.eta_w": 300.0, "water.s_E": 3e-3}


@pytest.mark.skipif(not READY, reason="no GrainLearning environment (peers.py --setup)")
def test_the_peers_on_a_tiny_twin(tmp_path, capsys):
    (tmp_path / "column.toml").write_text(COLUMN)
    synth = ["synth", str(tmp_path / "column.toml"), "-o", str(tmp_path / "column.h5")]
    synth += ["--set", "water.s_E=3e-3", "--set", "water.eta_w=300", "--members", "4"]
    assert cli.main([*synth, "--observables", "water_front", "--every", "0.003"]) == 0
    (tmp_path / "fit.toml").write_text(FIT)
    (tmp_path / "truth.json").write_text(json.dumps(TRUTH))
    out, work = tmp_path / "peers.json", tmp_path / "work"
    argv = [str(tmp_path / "fit.toml"), "--truth", str(tmp_path / "truth.json")]
    argv += ["--budget", "24", "--gl-iterations", "2", "--work", str(work), "-o", str(out)]
    argv += ["--methods", "grainlearning,cma-es,lm-auto"]
    assert peers.main(argv) == 0
    report = json.loads(out.read_text())
    methods, summary = report["methods"], report["summary"]
    gl = methods["grainlearning"]
    # two iterations of 24 // (2 packings x 2 iterations) = 6 samples, 2 member runs each
    assert gl["version"] == "2.0.5" and gl["settings"]["samples"] == 6
    assert gl["curve"]["member_runs"] == [12, 24]
    # the jdem fits stop at the first iteration past the budget (CMA-ES: 4 + 3 ln 2 = 6
    # candidates of 2 packings per generation, after the start's 2 runs)
    assert 24 <= methods["cma-es"]["member_runs"] <= 24 + 12
    assert methods["lm-auto"]["method_settings"]["estimator"] == "forward"  # smooth: trusted
    # the data identify s_E and leave eta_w flat; every method's final values, evaluated by
    # the command, have the loss that its own record reports
    assert summary["identified"] == ["water.s_E"]
    for name in ("cma-es", "lm-auto"):
        assert summary["loss"][name] == pytest.approx(methods[name]["loss"], rel=1e-9)
    # each jdem fit's identified direction (here the s_E one) is compared along it: every
    # method's final signed error is w . ln(value / truth)
    assert {d["identified_by"] for d in summary["directions"]} == {"cma-es", "lm-auto"}
    for d in summary["directions"]:
        w = d["combination"]
        assert abs(w["water.s_E"]) > 0.9
        for name, e in d["methods"].items():
            final = methods[name]["final"]
            along = sum(w[n] * math.log(final[n]["value"] / TRUTH[n]) for n in TRUTH)
            assert e["error"][-1] == pytest.approx(along, abs=1e-9)
    # on 8 fresh packings (the fit's uncertainty_members): the truth, every method's final
    # values, and each of those moved along each identified direction w onto the truth's
    # coordinate there, with nothing changed across w
    fresh = summary["loss_fresh"]
    assert summary["fresh_packings"] == 8 and all(math.isfinite(v) for v in fresh.values())
    points = json.loads((work / "final_points.fresh8.json").read_text())["points"]
    names = list(TRUTH)
    for d in summary["directions"]:
        w = [d["combination"][n] for n in names]
        for name, e in d["methods"].items():
            label = f"{name} at the truth along {d['identified_by']}"
            assert e["loss_fresh"] == fresh[name] and e["loss_fresh_at_truth_along"] == fresh[label]
            moved = [math.log(v / TRUTH[n]) for v, n in zip(points[label], names, strict=True)]
            final = [math.log(v / TRUTH[n]) for v, n in zip(points[name], names, strict=True)]
            assert sum(a * b for a, b in zip(w, moved, strict=True)) == pytest.approx(0, abs=1e-9)
            step = [a - b for a, b in zip(moved, final, strict=True)]
            along = sum(a * b for a, b in zip(w, step, strict=True))
            assert all(
                s == pytest.approx(along * c, abs=1e-9) for s, c in zip(step, w, strict=True)
            )
    # GrainLearning's posterior mean of s_E moved from the prior's centre (1e-3, 3 x off)
    # towards the truth
    start = abs(math.log(1e-3 / TRUTH["water.s_E"]))
    assert gl["final"]["water.s_E"]["error_log"] < 0.5 * start
    # a re-run skips every method done and gives the same report
    capsys.readouterr()
    assert peers.main(argv) == 0
    printed = capsys.readouterr().out
    assert all(f"{m}: done" in printed for m in methods)
    again = json.loads(out.read_text())
    assert again["methods"] == methods and again["summary"] == summary
    # a method's fit that a study ran already is read, not run again, when it is that
    # method's fit of this file at this budget; another method's is refused before any run
    fit = work / "lm-auto.fit.h5"
    assert peers.main([*argv, "--reuse", f"lm-auto={fit}"]) == 0
    assert json.loads(out.read_text())["methods"]["lm-auto"]["final"] == methods["lm-auto"]["final"]
    with pytest.raises(SystemExit, match="differs in method.estimator, method.optimizer"):
        peers.main([*argv, "--reuse", f"cma-es={fit}"])
    with pytest.raises(SystemExit, match="differs in method.budget"):
        peers.main([*argv, "--methods", "lm-auto", "--budget", "30", "--reuse", f"lm-auto={fit}"])


def test_a_method_fit_file_keeps_the_fit_but_its_method(tmp_path):
    """The fit file a jdem method runs: the same parameters and experiments (paths made
    absolute), the method's optimiser and budget, and no setting of another estimator."""
    from jdem.calibrate.spec import load_fit, parse_fit

    (tmp_path / "column.toml").write_text(COLUMN)
    (tmp_path / "column.h5").write_bytes(b"")
    text = FIT.replace("members = 2", 'members = 2\nestimator = "forward"\nwindow = 0.01')
    text = text.replace('name = "column"', 'name = "column"\nset = { duration = 0.02 }')
    (tmp_path / "fit.toml").write_text(text)
    spec = load_fit(tmp_path / "fit.toml")
    derived = parse_fit(
        peers.derived_fit(tmp_path / "fit.toml", spec, peers.method_settings("lm-smoothed", 12.0))
    )
    assert derived.space == spec.space
    (e,) = derived.experiments
    assert e.scene == str(tmp_path / "column.toml") and e.overrides == {"duration": 0.02}
    m = derived.method
    assert (m["estimator"], m["optimizer"], m["budget"]) == ("smoothed", "levenberg-marquardt", 12)
    assert m["window"] is None and m["members"] == 2 and m["uncertainty"] == "gauss-newton"


def test_the_runs_to_cma_es_accuracy_count_where_the_error_stays_below_it():
    """A curve that dips below CMA-ES's final error and rises again has not reached it: the
    member runs counted are those after which it stays there; errors on a coefficient no fit
    identifies are left out."""

    def result(runs, errors, flat_final=5.0):
        final = {
            "a": {"error_log": errors[-1], "identifiability": "identified"},
            "b": {"error_log": flat_final, "identifiability": "not identified by these data"},
        }
        curve = {"member_runs": runs, "cost_forward_runs": runs, "error_log": []}
        curve["error_log"] = [[e, flat_final] for e in errors]
        summary = {"member_runs": runs[-1], "cost_forward_runs": runs[-1], "covered_95": {"a": 1}}
        return {"curve": curve, "final": final, **summary}

    results = {
        "cma-es": result([10, 20, 30, 40], [1.0, 0.5, 0.3, 0.2]),
        "lm-auto": result([4, 8, 12, 16], [0.1, 0.6, 0.15, 0.1]),
    }
    summary = peers.compare(results, ["a", "b"])
    assert summary["identified"] == ["a"]
    lm = summary["methods"]["lm-auto"]
    assert lm["final_max_error_log"] == 0.1 and lm["member_runs_to_cma_es_accuracy"] == 12
    assert lm["within_half_of_cma_es"]  # 12 <= 40 / 2


def test_the_errors_along_an_identified_direction_are_signed_and_counted_against_cma_es():
    """Along a direction a fit identifies, w . (psi - psi_truth) of every method's estimates,
    the final values last (at the method's total member runs); the runs to CMA-ES's final
    accuracy count where the error stays within it, the polished final value included;
    GrainLearning's posterior covers the truth when its mean is within 1.96 of its standard
    deviation along w (w' C w), here not."""
    from jdem.calibrate.space import Coefficient, ParameterSpace

    space = ParameterSpace(
        (Coefficient("a", 0.1, 10.0, 1.0), Coefficient("b", -1.0, 1.0, 0.0, "linear"))
    )
    truth = [1.0, 0.0]
    w = (0.6, 0.8)  # a unit direction in (ln a, b)

    def fit(runs, points, final, directions=()):
        curve = {"member_runs": runs, "values": [[math.exp(la), b] for la, b in points]}
        final = {"a": {"value": math.exp(final[0])}, "b": {"value": final[1]}}
        return {
            "curve": curve,
            "final": final,
            "member_runs": runs[-1] + 4,
            "directions": list(directions),
        }

    identified = {
        "combination": {"a": w[0], "b": w[1]},
        "information": 50.0,
        "information_se": 10.0,
        "value": 0.05,
        "interval_95": [-0.1, 0.2],
    }
    results = {
        # along w: 1.0, 0.4, -0.2 after its generations; final -0.2
        "cma-es": fit(
            [10, 20, 30], [(1.0, 0.5), (0.0, 0.5), (0.0, -0.25)], (0.0, -0.25), [identified]
        ),
        # along w: 0.6, 0.1, 0.3 at its iterations, then polished to 0.05
        "lm-smoothed": fit([6, 12, 14], [(1.0, 0.0), (0.5, -0.25), (0.5, 0.0)], (0.25, -0.125)),
        "grainlearning": fit([8, 16], [(0.0, 0.0), (-0.5, 0.0)], (-0.5, 0.0)),
    }
    results["grainlearning"]["member_runs"] = 16
    results["grainlearning"]["posterior_covariance_log"] = [[0.01, 0.0], [0.0, 0.01]]
    (d,) = peers.along_directions(results, space, truth)
    assert d["identified_by"] == "cma-es" and d["truth"] == 0.0 and d["covered_95"]
    cma, lm, gl = (d["methods"][m] for m in ("cma-es", "lm-smoothed", "grainlearning"))
    assert cma["error"] == pytest.approx([1.0, 0.4, -0.2, -0.2])
    assert cma["member_runs"] == [10, 20, 30, 34]
    assert lm["error"] == pytest.approx([0.6, 0.1, 0.3, 0.05])
    # within 0.2 at 12 runs, out at 14, back with the polish at 18: counted from 18
    assert lm["member_runs_to_cma_es_accuracy"] == 18 and lm["within_half_of_cma_es"] is False
    assert gl["error"] == pytest.approx([0.0, -0.3, -0.3])
    assert gl["member_runs_to_cma_es_accuracy"] is None
    assert gl["posterior_sd"] == pytest.approx(0.1) and gl["covered_95"] is False
