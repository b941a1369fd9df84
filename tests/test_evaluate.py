"""``jdem calibrate FIT.toml --evaluate POINTS.csv``: the fit's own loss at given coefficient
sets, for outside optimisers. On the 40-particle column (float64) a short CMA-ES fit records
the loss of its candidates; the command must give the same loss at the same values, with
residuals that are the printed predictions against the data, and refuse bad points files
before anything is built or compiled."""

import csv
import json

import h5py
import numpy as np
import pytest
from helpers.columns import COLUMN

from jdem import cli
from jdem.calibrate import fit

FIT = """
title = "column, two coefficients"
[parameters]
"water.eta_w" = { lower = 100.0, upper = 3000.0, start = 800.0 }
"water.s_E" = { lower = 1e-4, upper = 1e-2, start = 1e-3 }
[method]
optimizer = "cma-es"
popsize = 4
members = 2
budget = 16
uncertainty = "gauss-newton"
[[experiments]]
name = "column"
scene = "column.toml"
data = "column.h5"
"""


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """The column's synthetic data (eta_w = 300, s_E = 3e-3) and a two-generation CMA-ES fit:
    (folder, its history)."""
    d = tmp_path_factory.mktemp("evaluate")
    (d / "column.toml").write_text(COLUMN)
    synth = ["synth", str(d / "column.toml"), "-o", str(d / "column.h5"), "--noise", "0"]
    synth += ["--set", "water.s_E=3e-3", "--observables", "water_front", "--every", "0.003"]
    assert cli.main([*synth, "--members", "2"]) == 0
    (d / "fit.toml").write_text(FIT)
    assert cli.main(["calibrate", str(d / "fit.toml"), "-o", str(d / "fit.h5")]) == 0
    with h5py.File(d / "fit.h5") as f:
        history = {k: f["history"][k][()] for k in ("values", "loss", "runs")}
    return d, history


def _points(path, rows, header=("water.s_E", "water.eta_w")):
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(header)
        out.writerows(rows)


def test_the_loss_is_the_one_the_fit_recorded(fitted, capsys):
    """Every generation's best candidate (the start, then two generations of 4): the command's
    loss at its values equals the fit's, columns given in another order than the fit's."""
    d, history = fitted
    assert len(history["loss"]) == 3 and history["runs"][-1] == 2 + 2 * 4 * 2
    _points(d / "points.csv", [[repr(float(s)), repr(float(e))] for e, s in history["values"]])
    args = ["calibrate", str(d / "fit.toml"), "--evaluate", str(d / "points.csv")]
    assert cli.main([*args, "-o", str(d / "out.csv")]) == 0
    assert "3 points on 2 packings" in capsys.readouterr().out
    with open(d / "out.csv") as f:
        rows = list(csv.DictReader(f))
    loss = np.array([float(r["loss"]) for r in rows])
    np.testing.assert_allclose(loss, history["loss"], rtol=1e-9)
    assert all(r["failed"] == "" for r in rows)
    # the loss is half the sum of the squared residual columns; the residuals are the
    # predictions (mean over the packings) against the data, divided by the fit's sigma
    resid = np.array([[float(v) for k, v in r.items() if k.startswith("residual:")] for r in rows])
    pred = np.array([[float(v) for k, v in r.items() if k.startswith("predicted:")] for r in rows])
    np.testing.assert_allclose(0.5 * np.sum(resid**2, 1), loss, rtol=1e-12)
    assert cli.main([*args, "-o", str(d / "out.h5")]) == 0
    with h5py.File(d / "out.h5") as f:
        assert f.attrs["format"] == "jdem-evaluation"
        np.testing.assert_allclose(f["loss"][()], loss, rtol=1e-12)
        s = f["series/column/water_front"]
        np.testing.assert_allclose(s["predicted"][()], pred, rtol=1e-12)
        expected = (s["predicted"][()] - s["measured"][()]) / s["sigma"][()]
        np.testing.assert_allclose(f["residuals"][()], expected, rtol=1e-9, atol=1e-12)
        assert f["residuals"].shape == (3, 10)
    assert cli.main([*args, "-o", str(d / "out.csv")]) == 2  # exists: --force to replace it
    assert "exists; give --force" in capsys.readouterr().err


@pytest.mark.parametrize(
    "header, rows, said",
    [
        (("water.eta_w", "water.mu"), [["300", "0.5"]], "column 'water.mu' is not a fitted"),
        (("water.eta_w",), [["300"]], "no column for water.s_E"),
        (("water.eta_w", "water.s_E"), [["300", "3e-3"], ["300"]], "line 3: 1 values"),
        (("water.eta_w", "water.s_E"), [["300", "0.5"]], "line 2: water.s_E = '0.5': outside"),
        (("water.eta_w", "water.s_E"), [["3e4", "1e-3"]], "water.eta_w = '3e4': outside"),
        (("water.eta_w", "water.s_E"), [["300", "many"]], "water.s_E = 'many': not a number"),
        (("water.eta_w", "water.s_E"), [], "no point below the header"),
    ],
)
def test_bad_points_are_refused_before_anything_is_built(
    fitted, tmp_path, capsys, monkeypatch, header, rows, said
):
    d, _ = fitted

    def built(*args, **kwargs):
        raise AssertionError("the problem was built")

    monkeypatch.setattr(fit, "build_problem", built)
    _points(tmp_path / "bad.csv", rows, header)
    out = tmp_path / "out.csv"
    args = ["calibrate", str(d / "fit.toml"), "--evaluate", str(tmp_path / "bad.csv")]
    assert cli.main([*args, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"jdem: fit error: --evaluate {tmp_path / 'bad.csv'}" in err and said in err
    assert not out.exists()


def test_evaluate_runs_no_fit(fitted, capsys):
    d, _ = fitted
    args = ["calibrate", str(d / "fit.toml"), "--evaluate", str(d / "fit.toml")]
    assert cli.main([*args, "--resume"]) == 2
    assert "--evaluate runs no fit: leave out --resume" in capsys.readouterr().err
    assert cli.main([*args, "-o", str(d / "out.json")]) == 2
    assert "the evaluation table is .csv or .h5" in capsys.readouterr().err


def test_fresh_packings_are_the_ones_after_the_fits_own(fitted, tmp_path, capsys):
    """``--fresh 2`` runs packings 2 and 3 with the fit's residual weights: their mean
    prediction and the fit's own (packings 0, 1) average to the prediction of the same fit on 4
    packings, and the loss is that of the fresh mean against the data with the fit's sigma."""
    d, history = fitted
    _points(tmp_path / "p.csv", [[repr(float(s)), repr(float(e))] for e, s in history["values"]])
    (tmp_path / "four.toml").write_text(
        FIT.replace("members = 2", "members = 4")
        .replace('"column.toml"', repr(str(d / "column.toml")))
        .replace('"column.h5"', repr(str(d / "column.h5")))
    )
    tables = {}
    for name, fit_file, extra in [
        ("own", d / "fit.toml", []),
        ("fresh", d / "fit.toml", ["--fresh", "2"]),
        ("four", tmp_path / "four.toml", []),
    ]:
        out = tmp_path / f"{name}.h5"
        argv = ["calibrate", str(fit_file), "--evaluate", str(tmp_path / "p.csv"), "-o", str(out)]
        assert cli.main([*argv, *extra]) == 0
        with h5py.File(out) as f:
            s = f["series/column/water_front"]
            tables[name] = {k: s[k][()] for k in ("predicted", "measured", "sigma")}
            tables[name].update(loss=f["loss"][()], packings=json.loads(f.attrs["packings"]))
    assert "3 points on 2 fresh packings (2-3)" in capsys.readouterr().out
    own, fresh, four = tables["own"], tables["fresh"], tables["four"]
    assert (own["packings"], fresh["packings"], four["packings"]) == ([0, 2], [2, 2], [0, 4])
    assert np.max(np.abs(fresh["predicted"] - own["predicted"])) > 1e-6  # other packings
    np.testing.assert_allclose(
        0.5 * (own["predicted"] + fresh["predicted"]), four["predicted"], rtol=1e-9, atol=1e-12
    )
    np.testing.assert_array_equal(fresh["sigma"], own["sigma"])  # the fit's own weights
    r = (fresh["predicted"] - fresh["measured"]) / fresh["sigma"]
    np.testing.assert_allclose(fresh["loss"], 0.5 * np.sum(r**2, 1), rtol=1e-9)


def test_fresh_is_read_only_with_evaluate(fitted, capsys):
    d, _ = fitted
    assert cli.main(["calibrate", str(d / "fit.toml"), "--fresh", "4"]) == 2
    assert "--fresh 4: it is read only with --evaluate" in capsys.readouterr().err
