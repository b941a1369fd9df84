"""The calibration tools end to end on a tiny water column: ``jdem synth``, ``jdem calibrate``
with its fit file, JSON and figure, an interrupted fit resumed, bad specifications, and the
ensemble batch sharded over two (host) devices."""

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import types

import h5py
import numpy as np
import pytest
from helpers.columns import COLUMN

from jdem import checked, cli
from jdem.calibrate import fit
from jdem.calibrate import problem as problem_module
from jdem.calibrate.spec import FitError, load_fit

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


# --- a fit interrupted and resumed against the same fit uninterrupted --------------------------


@pytest.fixture(scope="module")
def resumed(folder):
    """The same fit under a binding budget three ways: uninterrupted, and interrupted after
    iteration 1 then resumed. A derivative run's cost is fixed (it is timed otherwise, and
    two separate fits would time it differently; a resumed fit reuses the stored one)."""
    (folder / "safe.toml").write_text(FIT.format(budget=12, iterations=20))
    spec = load_fit(folder / "safe.toml")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(problem_module.Problem, "_factor", lambda self, key, seconds: 2.5)
        whole = fit.run_fit(spec, folder / "whole.h5", log=lambda line: None)
        first, second = [], []

        def interrupted(line):
            first.append(line)
            if "iteration 1:" in line:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            fit.run_fit(spec, folder / "safe.h5", log=interrupted)
        with h5py.File(folder / "safe.h5") as f:
            stopped = dict(f.attrs)
        drawn = (folder / "safe.png").stat().st_size  # while the fit ran
        result = fit.run_fit(spec, folder / "safe.h5", resume=True, log=second.append)
    return types.SimpleNamespace(
        whole=whole, result=result, first=first, second=second, stopped=stopped, drawn=drawn
    )


def test_a_resumed_fit_ends_exactly_where_the_uninterrupted_fit_ends(folder, resumed):
    with h5py.File(folder / "whole.h5") as a, h5py.File(folder / "safe.h5") as b:
        assert a.attrs["status"] == b.attrs["status"] == "complete"
        assert a["history/cost"][-1] >= 12  # the budget binds
        for key in ("iteration", "theta", "loss", "cost", "lam", "accepted", "trial_loss"):
            np.testing.assert_array_equal(a[f"history/{key}"][()], b[f"history/{key}"][()])
        np.testing.assert_array_equal(a["result/theta"][()], b["result/theta"][()])
        assert b.attrs["costs"] == resumed.stopped["costs"]  # the first session's unit
    assert resumed.result["parameters"] == resumed.whole["parameters"]


def test_a_fit_plans_reports_progress_and_counts_its_wall_time(folder, resumed):
    plan = [line for line in resumed.first if "plan:" in line]
    assert len(plan) == 1 and "dt forced by the bounds: column: " in plan[0]
    assert re.search(r"budget of 12 forward-run equivalents is about [\d.]+ (s|min)", plan[0])
    stamp = r"\[\d\d:\d\d:\d\d, [\d.]+ (s|min) elapsed(, about [\d.]+ (s|min) left)?\]"
    evaluated = [line for line in resumed.first if "candidate evaluated in" in line]
    assert evaluated and all(re.search(stamp, line) for line in evaluated)
    assert any("left]" in line for line in evaluated)
    iteration = [line for line in resumed.first if "iteration 1:" in line]
    assert re.search(
        stamp + r" levenberg-marquardt iteration 1: loss \S+ at water.s_E=", iteration[0]
    )
    # the resumed session reuses the stored unit: no plan, no timing run
    assert not any("plan:" in line for line in resumed.second)
    assert any("(stored in" in line for line in resumed.second)
    # the wall time of both sessions
    with h5py.File(folder / "safe.h5") as f:
        total = float(f.attrs["wall_seconds"])
    assert 0 < resumed.stopped["wall_seconds"] < total == resumed.result["wall_seconds"]
    assert resumed.drawn > 10_000 and (folder / "safe.png").stat().st_size > 10_000


class _Overflow:
    """Widens every experiment's lists (two more slots per row) at the third evaluation of a
    fit, as an overflow replay widens them, while ``on``; records each ``evaluate`` call's
    widths (JSON-ready, as the fit file keeps them)."""

    def __init__(self, evaluate):
        self.evaluate, self.on, self.seen = evaluate, True, []

    def __call__(self, problem, thetas):
        problem._calls = getattr(problem, "_calls", 0) + 1
        if self.on and problem._calls == 3:
            for e in problem.experiments:
                e.states = checked.widen(e.states, e.system, factor=1, extra=2)
        self.seen.append(json.dumps(problem.list_widths()))
        return self.evaluate(problem, thetas)


def test_a_resumed_fit_and_an_evaluation_run_on_the_lists_the_fit_widened(folder, capsys):
    """The lists an overflow widened stay wide in the fit's process, and a run's program (so,
    under chaos, its loss) depends on their widths: after an interrupt the resumed fit starts
    on the stored widths, not the set-up ones, and ends where the uninterrupted fit ends;
    ``--evaluate --fit-file`` runs the fit's points on those widths and gives its losses, and
    so does the problem of :func:`fit.reopen`."""
    (folder / "wide.toml").write_text(FIT.format(budget=12, iterations=20))
    spec = load_fit(folder / "wide.toml")
    overflow = _Overflow(problem_module.Problem.evaluate)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(problem_module.Problem, "_factor", lambda self, key, seconds: 2.5)
        mp.setattr(problem_module.Problem, "evaluate", lambda s, thetas: overflow(s, thetas))
        fit.run_fit(spec, folder / "wide_whole.h5", log=lambda line: None)

        def interrupted(line):
            if "iteration 1:" in line:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            fit.run_fit(spec, folder / "wide.h5", log=interrupted)
        with h5py.File(folder / "wide.h5") as f:
            set_up, widened = f.attrs["weights_list_widths"], f.attrs["list_widths"]
        assert json.loads(widened) != json.loads(set_up)  # the overflow came before the stop
        overflow.on, overflow.seen = False, []
        fit.run_fit(spec, folder / "wide.h5", resume=True, log=lambda line: None)
        # the weights at the set-up widths, then every run of the resumed fit on the wide ones
        assert overflow.seen[0] == set_up and set(overflow.seen[1:]) == {widened}
        with h5py.File(folder / "wide_whole.h5") as a, h5py.File(folder / "wide.h5") as b:
            for key in ("iteration", "theta", "loss", "cost", "trial_loss"):
                np.testing.assert_array_equal(a[f"history/{key}"][()], b[f"history/{key}"][()])
            assert a.attrs["list_widths"] == b.attrs["list_widths"] == widened
            values, loss = b["history/values"][()], b["history/loss"][()]
        (folder / "wide_points.csv").write_text(
            "water.s_E\n" + "".join(f"{float(v)!r}\n" for v in values[:, 0])
        )
        overflow.seen = []
        args = [
            "calibrate",
            str(folder / "wide.toml"),
            "--evaluate",
            str(folder / "wide_points.csv"),
        ]
        out = folder / "wide_points.out.csv"
        assert cli.main([*args, "--fit-file", str(folder / "wide.h5"), "-o", str(out)]) == 0
        assert overflow.seen[0] == set_up and set(overflow.seen[1:]) == {widened}
        # a study reopens the fit file as --report does: on its lists, with its losses
        problem, _ = fit.reopen(spec, folder / "wide.h5", log=lambda line: None)
        assert problem.list_widths() == json.loads(widened)
        with h5py.File(folder / "wide.h5") as f:
            theta = f["history/theta"][-1]
        assert problem.evaluate(theta[None]).loss[0] == pytest.approx(loss[-1], rel=1e-12)
    with open(out) as f:
        np.testing.assert_allclose([float(r["loss"]) for r in csv.DictReader(f)], loss, rtol=1e-12)
    assert (
        cli.main([*args, "--fit-file", str(folder / "column.h5"), "-o", str(out), "--force"]) == 2
    )
    assert "--fit-file" in capsys.readouterr().err  # data, not a fit of wide.toml
    assert cli.main(["calibrate", str(folder / "wide.toml"), "--fit-file", str(out)]) == 2
    assert "it is read only with --evaluate" in capsys.readouterr().err


@pytest.mark.parametrize(
    "at, waits_for",
    [
        ("plan:", "the set-up: loading the scenes, one compile and one timed forward run"),
        ("iteration 0:", "the current iteration (for CMA-ES its whole generation) or chunk"),
    ],
)
def test_an_interrupt_in_a_fit_says_what_it_waits_for(folder, capfd, at, waits_for):
    (folder / "stop.toml").write_text(FIT.format(budget=10, iterations=1))
    out = folder / f"stop{len(at)}.h5"

    def interrupt(line):  # Ctrl-C as the fit reaches ``at``
        if at in line:
            os.kill(os.getpid(), signal.SIGINT)

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as at a terminal
    try:
        with pytest.raises(KeyboardInterrupt):
            fit.run_fit(load_fit(folder / "stop.toml"), out, log=interrupt)
    finally:
        signal.signal(signal.SIGINT, previous)
    err = capfd.readouterr().err
    assert f"jdem: interrupt: stopping at the next safe point (after {waits_for}" in err
    if at == "plan:":
        assert not out.exists()  # stopped before the fit file was started
    else:
        with h5py.File(out) as f:
            assert f.attrs["status"] == "interrupted; continue with --resume"
            assert list(f["history/iteration"]) == [0]


def _copy_fit(folder, tmp_path):
    for name in ("column.toml", "column.h5", "safe.toml", "safe.h5"):
        shutil.copy(folder / name, tmp_path / name)
    return tmp_path / "safe.h5"


@pytest.mark.parametrize(
    "tamper, message",
    [
        ("state", "state/ does not match its sha256 digest"),
        ("data", "experiments[0].data ("),
        ("scene", "experiments[0].scene ("),
    ],
)
def test_resume_refuses_a_tampered_fit_file_or_changed_inputs(
    folder, resumed, tmp_path, capsys, tamper, message
):
    out = _copy_fit(folder, tmp_path)
    if tamper == "state":
        with h5py.File(out, "a") as f:
            f["state/theta"][...] = 0.0
    elif tamper == "data":
        with h5py.File(tmp_path / "column.h5", "a") as f:
            f["series/water_front/value"][0] += 1e-6
    else:
        (tmp_path / "column.toml").write_text(COLUMN.replace("eta_g = 1.0", "eta_g = 1.1"))
    before = out.read_bytes()
    args = ["calibrate", str(tmp_path / "safe.toml"), "-o", str(out), "--resume"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert out.read_bytes() == before  # refused before the file is opened for writing


def test_a_scene_is_fingerprinted_by_its_settings_less_the_fitted_coefficients(
    folder, resumed, tmp_path
):
    """The fit sets s_E in every run: its value in the scene file, and the file's comments,
    cannot change a run, so they leave the fingerprint alone; another coefficient does not.
    A fit file from older jdem (the scene's text hashed) matches while the text is unchanged."""
    out = _copy_fit(folder, tmp_path)
    spec = load_fit(tmp_path / "safe.toml")
    with h5py.File(out) as f:
        stored = json.loads(f.attrs["inputs"])
    assert fit.changed_inputs(spec, stored) == []
    legacy = {**stored, "experiments[0].scene": fit._sha256(COLUMN.encode())}
    assert fit.changed_inputs(spec, legacy) == []
    scene = tmp_path / "column.toml"
    assert "s_E = 1e-3" in COLUMN
    scene.write_text("# the column\n" + COLUMN.replace("s_E = 1e-3", "s_E = 5e-3"))
    assert fit.changed_inputs(spec, stored) == []
    assert fit.changed_inputs(spec, legacy) == [f"experiments[0].scene ({scene})"]
    scene.write_text(COLUMN.replace("eta_g = 1.0", "eta_g = 1.1"))
    assert fit.changed_inputs(spec, stored) == [f"experiments[0].scene ({scene})"]


def test_a_failed_report_leaves_the_complete_fit_complete(
    folder, resumed, tmp_path, monkeypatch, capsys
):
    out = _copy_fit(folder, tmp_path)

    def no_timing(self, theta):
        raise AssertionError("--report times a forward run again")

    def blows_up(*args, **kwargs):
        raise RuntimeError("a run near the fit failed: column: member 0 stopped at step 9")

    monkeypatch.setattr(problem_module.Problem, "measure_unit", no_timing)
    monkeypatch.setattr(fit, "estimate_uncertainty", blows_up)
    args = ["calibrate", str(tmp_path / "safe.toml"), "-o", str(out), "--report"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "the uncertainty at the fit: a run near the fit failed" in err
    assert "smaller method.uncertainty_step" in err and "Traceback" not in err
    with h5py.File(out) as f:
        assert f.attrs["status"] == "complete"


def test_a_set_duration_ends_the_fitted_data(folder):
    text = FIT.format(budget=10, iterations=1).replace(
        'data = "column.h5"', 'data = "column.h5"\nset = { duration = 0.015 }'
    )
    (folder / "short.toml").write_text(text)
    problem, _ = fit.build_problem(load_fit(folder / "short.toml"), log=lambda line: None)
    (exp,) = problem.experiments
    assert exp.series["water_front"].coordinate.max() <= 0.015 + 1e-12
    assert exp.horizon <= 0.015 + exp.frame_dt


@pytest.mark.parametrize(
    "edit, message",
    [
        (('data = "column.h5"', 'data = "column.h5"\nhorizon = 0.001'), "before every measured"),
        (('data = "column.h5"', 'data = "column.h5"\noffset = { front = 0.003 }'), "offset.front"),
        (
            ('data = "column.h5"', 'data = "column.h5"\nset = { output_interval = 0.01 }'),
            "coarser than the 0.003 s spacing",
        ),
        (('"water.s_E"', '"dt"'), "dt cannot be fitted"),
        (('optimizer = "levenberg-marquardt"', 'optimizer = "cma-es"\npopsize = 1'), "popsize"),
    ],
)
def test_bad_set_ups_end_in_a_message_before_any_compile(
    folder, capsys, edit, message, monkeypatch
):
    def no_compile(*args, **kwargs):
        raise AssertionError("compiled before the set-up was checked")

    monkeypatch.setattr(problem_module.Problem, "measure_unit", no_compile)
    (folder / "bad.toml").write_text(FIT.format(budget=10, iterations=1).replace(*edit))
    assert cli.main(["calibrate", str(folder / "bad.toml"), "-o", str(folder / "bad.h5")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_synth_refuses_bad_options_with_a_message(folder, capsys):
    args = ["synth", str(folder / "column.toml"), "-o", str(folder / "never.h5")]
    assert cli.main([*args, "--observables", "water_frnt"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'water_front'" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exit_:
        cli.main([*args, "--observables", "water_front", "--noise", "-1"])
    assert exit_.value.code == 2 and "argument --noise: -1: must be >= 0" in capsys.readouterr().err
    assert not (folder / "never.h5").exists()


def test_a_wall_time_budget_not_above_zero_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["calibrate", "no-such-fit.toml", "--max-time", "0"])
    assert exit_.value.code == 2
    assert "argument --max-time: 0: must be > 0" in capsys.readouterr().err
    with pytest.raises(FitError, match=r"--max-time = -1: expected a positive number"):
        fit.run_fit(None, "never.h5", max_time=-1)
