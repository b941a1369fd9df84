"""``jdem design`` end to end on a tiny water column: the report, table and figure from a
candidates file and from the default lab measurements, and the refusals (an existing output,
bad candidates) before anything is compiled."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.columns import column_toml

from jdem import cli
from jdem.calibrate import design
from jdem.calibrate import problem as problem_module

COLUMN = column_toml(0.045)

FIT = """
title = "column"
[parameters]
"water.s_E" = { lower = 1e-4, upper = 1e-2, start = 1e-3 }
"water.eta_w" = { lower = 10.0, upper = 1e4, start = 300.0 }
[method]
members = 2
[[experiments]]
name = "column"
scene = "column.toml"
data = "column.h5"
"""

CANDIDATES = """
[[candidate]]
experiment = "column"
observable = "water_depth"
times = { start = 0.003, stop = 0.045, every = 0.003 }
sigma = 1e-3
place = 0.02

[[candidate]]
experiment = "column"
observable = "surface_velocity"
times = [0.009, 0.018, 0.027, 0.036, 0.045]
sigma = 0.02
at = 0.02
label = "PIV at 2 cm"
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("design")
    (d / "column.toml").write_text(COLUMN)
    (d / "fit.toml").write_text(FIT)
    (d / "candidates.toml").write_text(CANDIDATES)
    synth = ["synth", str(d / "column.toml"), "-o", str(d / "column.h5")]
    synth += ["--observables", "water_front", "--every", "0.003", "--members", "2"]
    assert cli.main(synth + ["--noise", "0"]) == 0
    return d


def test_design_writes_its_report_table_and_figure(folder, capsys):
    out = folder / "out" / "design.json"
    args = ["design", str(folder / "fit.toml"), "--candidates", str(folder / "candidates.toml")]
    assert cli.main(args + ["-o", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["coefficients"] == ["water.s_E", "water.eta_w"]
    assert set(report["candidates"]) == {"column:water_depth at x = 0.02 m", "PIV at 2 cm"}
    for entry in report["candidates"].values():
        assert set(entry["information"]) == {"water.s_E", "water.eta_w"}
        assert all(v >= 0 for v in entry["information"].values())
    assert len(report["current"]["directions"]) == 2
    assert isinstance(report["statement"], str) and report["cost_forward_runs"] > 0
    assert report["packings"] == 8 and report["fit_members"] == 2 and report["step"] == 0.3
    assert report["theta"] == pytest.approx({"water.s_E": 1e-3, "water.eta_w": 300.0})
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    said = capsys.readouterr().out
    assert "expected information about each ln(coefficient)" in said
    assert "PIV at 2 cm" in said and report["statement"] in said
    assert "forward-run equivalents" in said
    # the report exists: refused without --force, before any work
    assert cli.main(args + ["-o", str(out)]) == 2
    assert "exists; give --force to replace it" in capsys.readouterr().err


def test_design_without_candidates_tries_the_default_lab_measurements(folder, capsys):
    out = folder / "default.json"
    out.write_text("old")
    assert cli.main(["design", str(folder / "fit.toml"), "-o", str(out), "--force"]) == 0
    report = json.loads(out.read_text())
    # a water column without gravel or dam: three depth gauges, one velocity section and the
    # force on the tank's end wall
    names = set(report["candidates"])
    assert names == {
        "column:water_depth at x = 0.03 m",
        "column:water_depth at x = 0.06 m",
        "column:water_depth at x = 0.09 m",
        "column:surface_velocity at x = 0.06 m",
        "column:end_wall_force_x",
    }
    # each candidate's directions (the measurement alone) and those with every candidate
    for c in report["candidates"].values():
        assert len(c["directions"]) == len(report["coefficients"])
    assert len(report["directions_with_every_candidate"]) == len(report["coefficients"])
    assert out.with_suffix(".png").is_file()


@pytest.mark.parametrize(
    "text, message",
    [
        (
            CANDIDATES.replace('"water_depth"', '"depth"'),
            r"candidate\[0\]: candidate observable = 'depth': unknown; known: captured_fraction",
        ),
        (
            CANDIDATES.replace("place = 0.02\n", ""),
            r"candidate\[0\]: candidate column:water_depth: place = None: water_depth needs "
            r"its place: the x \[m\] of the gauge",
        ),
        (
            CANDIDATES.replace('experiment = "column"', 'experiment = "flume"', 1),
            r"experiment = 'flume': the fit has no such experiment \(it has: column\)",
        ),
        (
            CANDIDATES.replace("sigma = 1e-3", "sigma = 1e-3\ncolour = 1"),
            r"candidate\[0\].colour: unknown key",
        ),
        (
            CANDIDATES.replace("every = 0.003", "every = 0.001"),
            r"coarser than the 0.001 s spacing",
        ),
        (
            CANDIDATES.replace('"surface_velocity"', '"pillar_force_x"').replace("at = 0.02", ""),
            r"profiles \['pillar_force'\] do not exist",
        ),
        ("[candidate]\nexperiment = 1\n", r"expected \[\[candidate\]\] tables only"),
    ],
)
def test_bad_candidates_end_in_a_message_before_any_compile(
    folder, tmp_path, capsys, monkeypatch, text, message
):
    def no_compile(*args, **kwargs):
        raise AssertionError("compiled before the candidates were checked")

    monkeypatch.setattr(problem_module.Problem, "measure_unit", no_compile)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "design.json"
    code = cli.main(["design", str(folder / "fit.toml"), "--candidates", str(path), "-o", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("jdem: error: ")
    assert re.search(message, err), err
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_a_missing_candidates_file_is_named(folder, tmp_path, capsys):
    out = tmp_path / "design.json"
    args = ["design", str(folder / "fit.toml"), "--candidates", str(tmp_path / "none.toml")]
    assert cli.main(args + ["-o", str(out)]) == 2
    assert "none.toml: cannot read" in capsys.readouterr().err


def test_the_candidates_file_may_give_grids_and_lists():
    (depth, piv) = design.parse_candidates(CANDIDATES)
    assert len(depth.times) == 15 and depth.times[-1] == pytest.approx(0.045)
    assert piv.place == 0.02 and piv.name == "PIV at 2 cm"
    twice = CANDIDATES + "[[candidate]]" + CANDIDATES.split("[[candidate]]")[1]
    with pytest.raises(ValueError, match="given twice"):
        design.parse_candidates(twice)


def test_ctrl_c_during_the_design_compile_stops_cleanly_and_writes_nothing(folder, tmp_path):
    """The interrupt policy of the compiling commands: Ctrl-C at the first XLA compile waits
    for it, then ends with status 130, no traceback and no report."""
    out = tmp_path / "design.json"
    argv = ["design", str(folder / "fit.toml"), "-o", str(out)]
    code = (
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
        f"import sys, jdem.cli; sys.exit(jdem.cli.main({argv!r}))"
    )
    repo = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "JDEM_SIGNAL_AT": "compile"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [repo, env.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )
    assert proc.returncode == 130, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "stopping at the next safe point (after the current compile or member runs)" in (
        proc.stderr
    )
    assert "interrupted; nothing was written" in proc.stderr
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_synth_measures_a_located_observable_at_its_place(folder):
    """``NAME@PLACE`` makes a located series: stored with its place, non-negative, its sigma
    at least the instrument floor; the fit and the design read it like an imported one."""
    from jdem.calibrate import synth
    from jdem.data import read_measured

    out = folder / "gauge.h5"
    args = ["synth", str(folder / "column.toml"), "-o", str(out), "--every", "0.003"]
    args += ["--observables", "water_front,water_depth@0.02", "--members", "2", "--noise", "0"]
    assert cli.main(args) == 0
    depth = read_measured(out).series["water_depth@0.02"]
    assert depth.observable == "water_depth" and depth.at == 0.02
    assert depth.value.min() >= 0 and depth.value.max() > 0.01  # the 40 mm column at 2 cm
    assert depth.sigma.min() >= synth.RESOLUTION["water_depth"]


@pytest.mark.parametrize(
    "entry, message",
    [
        ("water_depth", "'water_depth': water_depth needs its place"),
        ("water_depth@2cm", "'water_depth@2cm': the place '2cm' is not a number"),
        ("water_front@0.02", "'water_front@0.02': water_front is not measured at a place"),
        ("captured_volume@0.01", "'captured_volume@0.01': expected the .*two numbers"),
    ],
)
def test_synth_refuses_a_located_observable_without_a_good_place(entry, message):
    from jdem.calibrate import synth
    from jdem.data import DataError

    with pytest.raises(DataError, match=message):
        synth.located(entry)
