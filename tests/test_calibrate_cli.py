"""The calibration tools end to end on a tiny water column: ``jdem synth``, ``jdem calibrate``
with its fit file, JSON and figure, an interrupted fit resumed, bad specifications, and the
ensemble batch sharded over two (host) devices."""

import json
import os
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from jdem import cli
from jdem.calibrate import fit
from jdem.calibrate.spec import load_fit

COLUMN = """
precision = "float64"
duration = 0.03
output_interval = 0.003
[domain]
length = 0.12
width = 0.0124
height = 0.06
[[particles]]
kind = "water"
diameter = 0.006
count = 40
region = { min = [0.0, 0.0, 0.0], max = [0.025, 0.0124, 0.040] }
packing = "fcc"
spacing = 1.0205
jitter = 0.005
seed = 1
[water]
eta_w = 300.0
eta_g = 1.0
s_E = 1e-3
[observe]
front_quantile = 0.9
"""

FIT = """
title = "column"
[parameters]
"water.s_E" = {{ lower = 1e-4, upper = 1e-2, start = 1e-3 }}
[method]
estimator = "forward"
optimizer = "levenberg-marquardt"
members = 1
budget = {budget}
max_iterations = {iterations}
uncertainty_step = 0.02
[[experiments]]
name = "column"
scene = "column.toml"
data = "column.h5"
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    (d / "column.toml").write_text(COLUMN)
    code = cli.main(
        [
            "synth",
            str(d / "column.toml"),
            "-o",
            str(d / "column.h5"),
            "--set",
            "water.s_E=3e-3",
            "--observables",
            "water_front",
            "--every",
            "0.003",
            "--members",
            "2",
            "--noise",
            "0",
        ]
    )
    assert code == 0
    return d


def test_synth_writes_marked_synthetic_data_with_its_truth(folder):
    with h5py.File(folder / "column.h5") as f:
        assert bool(f.attrs["synthetic"])
        assert json.loads(f.attrs["truth"])["water.s_E"] == 3e-3
        assert len(f["series/water_front/value"]) == 10


def test_calibrate_fits_resumes_and_reports(folder, capsys, monkeypatch):
    (folder / "fit.toml").write_text(FIT.format(budget=1000, iterations=1))
    out = folder / "fit.h5"
    assert cli.main(["calibrate", str(folder / "fit.toml"), "-o", str(out)]) == 0
    with h5py.File(out) as f:
        # iteration 0 (the start) and iteration 1
        assert f.attrs["status"] == "complete" and len(f["history/loss"]) == 2
        first = f["history/values"][-1]
    # "interrupted" after one iteration: resume with a larger iteration limit continues
    (folder / "fit.toml").write_text(FIT.format(budget=1000, iterations=8))
    assert cli.main(["calibrate", str(folder / "fit.toml"), "-o", str(out), "--resume"]) == 0
    with h5py.File(out) as f:
        hist = f["history/iteration"][()]
        assert hist[0] == 0 and len(hist) > 2 and np.all(np.diff(hist) == 1)
        np.testing.assert_allclose(f["history/values"][1], first)
        assert "profiles/column/water_front/fitted" in f
    result = json.loads(out.with_suffix(".json").read_text())
    p = result["parameters"]["water.s_E"]
    assert abs(np.log(p["value"] / 3e-3)) <= 2.5 * p["sigma_log"] + 0.05
    assert result["truth"] == {"water.s_E": 3e-3} and result["cost_forward_runs"] > 0
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert "water.s_E = " in capsys.readouterr().out
    # the uncertainty settings may change on --report: the ensemble sigma on 3 fresh packings
    ensemble = FIT.format(budget=1000, iterations=8).replace(
        "uncertainty_step = 0.02",
        'uncertainty = "ensemble"\nuncertainty_members = 3\nuncertainty_step = 0.3',
    )
    (folder / "ensemble.toml").write_text(ensemble)
    args = ["calibrate", str(folder / "ensemble.toml"), "-o", str(out), "--report"]
    assert cli.main(args) == 0
    again = json.loads(out.with_suffix(".json").read_text())
    assert again["uncertainty_method"] == "ensemble" and again["iterations"] == result["iterations"]
    assert again["wall_seconds"] == result["wall_seconds"]  # the fit's, not the report's
    p = again["parameters"]["water.s_E"]
    assert p["value"] == result["parameters"]["water.s_E"]["value"]
    assert abs(np.log(p["value"] / 3e-3)) <= 2.5 * p["sigma_log"] + 0.05
    printed = capsys.readouterr().out
    assert again["chi2_fresh"] > 0 and "fresh packings" in printed
    # one coefficient: its one direction, +1 water.s_E, with the coefficient's own sigma
    assert "direction (log values) +1.00 water.s_E: sigma" in printed
    (direction,) = again["directions"]
    assert direction["sigma_log"] == pytest.approx(p["sigma_log"], rel=1e-9)
    # a 4th packing on --report: the 3 stored members are reused, only the new one runs
    with h5py.File(out) as f:
        three = f["result/member_residuals"][()]
    more = ensemble.replace("uncertainty_members = 3", "uncertainty_members = 4")
    (folder / "ensemble.toml").write_text(more)
    assert cli.main(args) == 0
    assert "the residuals of 3 are stored at this fit and reused" in capsys.readouterr().out
    with h5py.File(out) as f:
        four = f["result/member_residuals"][()]
    assert four.shape[1] == 4 and np.array_equal(four[:, :3], three)
    # back to 3: no member run, and exactly the first 3-member analysis
    (folder / "ensemble.toml").write_text(ensemble)
    assert cli.main(args) == 0
    last = json.loads(out.with_suffix(".json").read_text())
    assert last["uncertainty_cost_forward_runs"] == 0
    assert last["parameters"]["water.s_E"]["sigma_log"] == p["sigma_log"]
    with h5py.File(out) as f:  # the 4th packing's runs stay in the file
        np.testing.assert_array_equal(f["result/member_residuals"][()], four)
    # an uncertainty interrupted between two chunks of packings continues from the stored ones
    monkeypatch.setattr(fit, "UNCERTAINTY_CHUNK", 2)
    (folder / "ensemble.toml").write_text(
        ensemble.replace("uncertainty_members = 3", "uncertainty_members = 8")
    )
    spec = load_fit(folder / "ensemble.toml")
    lines = []

    def interrupted(line):  # Ctrl-C as the second chunk (packings 7-8) starts
        lines.append(line)
        if len(lines) > 1 and "6 of 8 fresh packings are stored" in lines[-2]:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit.run_fit(spec, out, report_only=True, log=interrupted)
    with h5py.File(out) as f:
        assert f.attrs["status"] == "interrupted; continue with --report"
        six = f["uncertainty_progress/member_residuals"][()]
        np.testing.assert_array_equal(f["result/member_residuals"][()], four)
    assert six.shape[1] == 6 and np.array_equal(six[:, :4], four)
    lines.clear()
    result = fit.run_fit(spec, out, report_only=True, log=lines.append)
    assert any("the residuals of 6 are stored at this fit and reused" in s for s in lines)
    with h5py.File(out) as f:
        eight = f["result/member_residuals"][()]
        assert "uncertainty_progress" not in f and f.attrs["status"] == "complete"
    assert eight.shape[1] == 8 and np.array_equal(eight[:, :6], six)
    # the 2 packings run after the resume cost 2 x (1 + 2P) member runs, P = 1
    assert result["uncertainty_cost_forward_runs"] == pytest.approx(6)


def test_resume_with_another_specification_is_refused(folder, capsys):
    stored = FIT.format(budget=10, iterations=1)
    out = folder / "started.h5"
    with h5py.File(out, "w") as f:
        f.attrs.update(format="jdem-fit", spec=stored, status="interrupted")
        f.create_group("history")
    before = out.read_bytes()
    changed = (
        stored.replace("start = 1e-3", "start = 2e-3")
        .replace("members = 1", "members = 2")
        .replace("budget = 10", "budget = 50")  # budget and iteration limit may change
        .replace("max_iterations = 1", "max_iterations = 5")
    )
    (folder / "changed.toml").write_text(changed)
    args = ["calibrate", str(folder / "changed.toml"), "-o", str(out), "--resume"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "parameters.water.s_E.start: file 0.001, now 0.002" in err
    assert "method.members: file 1, now 2" in err
    assert "budget: file" not in err and "max_iterations: file" not in err
    assert out.read_bytes() == before  # refused before the file is opened for writing
    with h5py.File(out, "a") as f:
        f.attrs["format"] = "something-else"
    (folder / "same.toml").write_text(stored)
    assert cli.main(["calibrate", str(folder / "same.toml"), "-o", str(out), "--resume"]) == 2
    assert "not a jdem fit file (format 'something-else'" in capsys.readouterr().err


def test_trust_check_from_the_command_line(folder, capsys):
    (folder / "trust.toml").write_text(FIT.format(budget=10, iterations=1))
    out = folder / "trust.h5"
    assert cli.main(["calibrate", str(folder / "trust.toml"), "-o", str(out), "--trust"]) == 0
    report = json.loads(out.with_suffix(".trust.json").read_text())
    # short and smooth: forward mode agrees with both central differences
    assert min(report["cosine"]) > 0.99 and report["fd_cosine"] > 0.99
    assert 0 < report["trust_horizon"][0] <= 0.031  # at most the run (its last frame)
    assert "trust horizon" in capsys.readouterr().out


@pytest.mark.parametrize(
    "edit, message",
    [
        (("column.h5", "missing.h5"), "missing.h5"),
        (('"water.s_E"', '"water.sE"'), "did you mean 'water.s_E'"),
    ],
)
def test_bad_fits_end_in_a_message_and_exit_2(folder, capsys, edit, message):
    (folder / "bad.toml").write_text(FIT.format(budget=10, iterations=1).replace(*edit))
    assert cli.main(["calibrate", str(folder / "bad.toml"), "-o", str(folder / "bad.h5")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


SPREAD = textwrap.dedent(
    """
    import functools
    import numpy as np, jax, jdem
    from jdem import members
    from jdem.calibrate import experiment, problem as P, synth
    from jdem.calibrate.experiment import Experiment, member_scenes
    from jdem.calibrate.space import Coefficient, ParameterSpace
    assert jax.device_count() == 2
    space = ParameterSpace((Coefficient("water.s_E", 1e-4, 1e-2, 1e-3),))
    scenes = member_scenes(SCENE, {"precision": "float64"}, 2)
    series = synth.template(scenes[0], ["water_front"], 0.003)
    thetas = np.array([[0.0], [0.5]])

    def run():
        problem = P.Problem([Experiment("c", scenes, series, space)], space)
        return problem.evaluate(thetas), problem.linearise(thetas[1], mode="forward")

    spread, jac = run()
    experiment.over_members = functools.partial(members.over_members, devices=jax.devices()[:1])
    plain, jac1 = run()
    np.testing.assert_allclose(spread.residuals, plain.residuals, rtol=1e-12)
    assert np.abs(plain.residuals[0] - plain.residuals[1]).max() > 1e-5  # thetas differ: ~1e-4
    np.testing.assert_allclose(jac.jacobian, jac1.jacobian, rtol=1e-10)
    assert np.abs(jac1.jacobian).max() > 0
    print("same")
    """
)


def test_a_population_spread_over_two_devices_gives_the_same_result(folder):
    """Two thetas x two packings on two host devices (each device one theta's two members, each
    with its own rebuild decisions) against all four as one batch on one device, in float64: the
    residuals, and at one theta the forward-mode Jacobian of its two packings (one per device;
    reverse mode over spread members: tests/test_members.py)."""
    env = {**os.environ, "JDEM_CPU_DEVICES": "2"}
    code = SPREAD.replace("SCENE", repr(str(folder / "column.toml")))
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "same" in proc.stdout
