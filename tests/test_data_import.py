"""`jdem data import` (jdem.data.csv_import): several series in one command, a time window, and
the mean and spread of repeat runs (docs/DATA.md). No simulation; each case well under a second.
"""

import math
import statistics
from pathlib import Path

import numpy as np
import pytest

from jdem import cli
from jdem.data import DataError, import_csv, import_runs, read_measured

ROOT = Path(__file__).resolve().parents[1]
KO_CSV = ROOT / "calibration/data/koshizuka_oka_1996.csv"

RUNS = [
    [(0, 62, 1.0, 2), (500, 80, 1.5, 2), (1000, 121, 2.0, 3), (2500, 150, 2.2, 3)],
    [(0, 60, 1.1, 1), (500, 84, 1.4, 2), (1000, 119, 2.1, 2), (2500, 155, 2.0, 4)],
    [(0, 61, 0.9, 2), (500, 82, 1.6, 3), (1000, 125, 1.9, 2), (2500, 149, 2.3, 3)],
]
"""Three repeat runs: (t [ms], front [mm], F [N], err [mm]) per row."""

FRONT = dict(observable="water_front", coordinate_column="t", value_column="front")
FRONT.update(units="mm", coordinate_units="ms")


def write_runs(tmp_path, runs=RUNS):
    paths = []
    for i, rows in enumerate(runs, 1):
        path = tmp_path / f"run{i}.csv"
        path.write_text("t,front,F,err\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
        paths.append(path)
    return paths


def column(k, runs=RUNS):
    """Column k of every run, row by row: [(run1, run2, run3), ...]."""
    return list(zip(*[[row[k] for row in rows] for rows in runs], strict=True))


def test_repeat_runs_are_their_mean_with_their_sample_standard_deviation(tmp_path):
    s = import_runs(write_runs(tmp_path), **FRONT)
    np.testing.assert_allclose(s.coordinate, [0.0, 0.5, 1.0, 2.5])
    np.testing.assert_allclose(s.value, [statistics.mean(v) * 1e-3 for v in column(1)])
    np.testing.assert_allclose(s.sigma, [statistics.stdev(v) * 1e-3 for v in column(1)])
    assert (s.units, s.coordinate_units) == ("m", "s")
    assert (
        s.source == "the mean and sample standard deviation of 3 runs: run1.csv, run2.csv, run3.csv"
    )


def test_repeat_runs_add_a_given_sigma_in_quadrature(tmp_path):
    paths = write_runs(tmp_path)
    s = import_runs(paths, **FRONT, sigma=0.5)
    np.testing.assert_allclose(
        s.sigma, [math.hypot(statistics.stdev(v), 0.5) * 1e-3 for v in column(1)]
    )
    s = import_runs(paths, **FRONT, sigma_column="err")
    rms = [math.sqrt(statistics.mean(e * e for e in errs)) for errs in column(3)]
    spread = [statistics.stdev(v) for v in column(1)]
    np.testing.assert_allclose(s.sigma, np.hypot(spread, rms) * 1e-3)


def test_repeat_runs_at_other_times_are_refused(tmp_path):
    shifted = [RUNS[0], [(t + (t == 500), *rest) for t, *rest in RUNS[1]]]
    with pytest.raises(
        DataError,
        match=r"run2\.csv: time\[1\] = 0\.501 \[s\], where .*run1\.csv has 0\.5: repeat runs",
    ):
        import_runs(write_runs(tmp_path, shifted), **FRONT)
    shorter = [RUNS[0], RUNS[1][:3]]
    with pytest.raises(DataError, match=r"run2\.csv: 3 points, where .*run1\.csv has 4"):
        import_runs(write_runs(tmp_path, shorter), **FRONT)
    s = import_runs(write_runs(tmp_path, shorter), **FRONT, until=1.0)  # the window they share
    np.testing.assert_allclose(s.coordinate, [0.0, 0.5, 1.0])


def test_runs_that_agree_exactly_need_a_sigma_of_their_own(tmp_path):
    same = [RUNS[0], RUNS[0]]
    with pytest.raises(
        DataError,
        match=r"at time = 0 \[s\] all 2 runs give 0\.062, so their spread gives sigma = 0",
    ):
        import_runs(write_runs(tmp_path, same), **FRONT)
    s = import_runs(write_runs(tmp_path, same), **FRONT, sigma=2)
    np.testing.assert_allclose(s.sigma, 2e-3)


def test_one_csv_needs_its_sigma(tmp_path):
    (path,) = write_runs(tmp_path, RUNS[:1])
    with pytest.raises(DataError, match=r"either a sigma column or a constant sigma"):
        import_runs([path], **FRONT)


def test_until_keeps_the_points_up_to_a_time_in_seconds(tmp_path):
    (path,) = write_runs(tmp_path, RUNS[:1])
    s = import_csv(path, **FRONT, sigma=1, until=0.5)
    np.testing.assert_allclose(s.coordinate, [0.0, 0.5])
    np.testing.assert_allclose(s.value, [0.062, 0.080])
    with pytest.raises(
        DataError,
        match=r"until \(--until\) = -0\.1: no point at or before it; the first is at 0 \[s\]",
    ):
        import_csv(path, **FRONT, sigma=1, until=-0.1)
    with pytest.raises(
        DataError,
        match=r"until \(--until\) = 0\.5: only a time series has a time window; deposit_height is",
    ):
        import_csv(
            path,
            **{**FRONT, "observable": "deposit_height", "coordinate_units": "mm"},
            sigma=1,
            time=0.6,
            until=0.5,
        )
    dimensionless = dict(
        observable="water_front", coordinate_column="T", value_column="Z", units="1"
    )
    dimensionless.update(coordinate_units="1", value_scale="L", coordinate_scale="sqrt(L/(2*g))")
    ko = import_csv(KO_CSV, **dimensionless, sigma=0.05, until=1.0)  # in the stored units, T
    np.testing.assert_array_equal(ko.coordinate, [0.0, 0.381, 0.769])


def cli_import(csvs, out, *args):
    return cli.main(
        ["data", "import", *map(str, csvs), "-o", str(out), "--source", "flume B", *args]
    )


def test_cli_imports_several_series_of_repeat_runs_in_one_command(tmp_path, capsys):
    paths, out = write_runs(tmp_path), tmp_path / "flume.h5"
    shared = ["--coordinate-column", "t", "--coordinate-units", "ms", "--until", "2"]
    front = [
        "--id",
        "water_front",
        "--observable",
        "water_front",
        "--value-column",
        "front",
        "--units",
        "mm",
    ]
    force = [
        "--id",
        "force",
        "--observable",
        "pillar_force_x",
        "--value-column",
        "F",
        "--units",
        "N",
        "--sigma",
        "0.05",
    ]
    assert cli_import(paths, out, *shared, *front, *force) == 0
    printed = capsys.readouterr().out
    assert "wrote series/water_front (3 points, water_front, mean of 3 runs)" in printed
    data = read_measured(out)
    assert list(data.series) == ["water_front", "force"] and data.title == "run1"
    f = data.series["force"]
    np.testing.assert_allclose(f.coordinate, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(f.value, [statistics.mean(v) for v in column(2)[:3]])
    np.testing.assert_allclose(
        f.sigma, [math.hypot(statistics.stdev(v), 0.05) for v in column(2)[:3]]
    )
    np.testing.assert_allclose(
        data.series["water_front"].sigma, [statistics.stdev(v) * 1e-3 for v in column(1)[:3]]
    )


def test_cli_a_series_option_after_an_id_overrides_the_shared_one(tmp_path):
    (path,), out = write_runs(tmp_path, RUNS[:1]), tmp_path / "one.h5"
    shared = ["--observable", "water_front", "--coordinate-column", "t", "--coordinate-units", "ms"]
    shared += ["--units", "mm", "--sigma-column", "err"]
    series = [
        "--id",
        "a",
        "--value-column",
        "front",
        "--id",
        "b",
        "--value-column",
        "err",
        "--sigma",
        "1",
    ]
    assert cli_import([path], out, *shared, *series) == 0
    data = read_measured(out)
    np.testing.assert_allclose(data.series["a"].sigma, [0.002, 0.002, 0.003, 0.003])
    np.testing.assert_allclose(data.series["b"].sigma, 1e-3)


COMPLETE = ["--observable", "water_front", "--coordinate-column", "t", "--coordinate-units", "ms"]
COMPLETE += ["--units", "mm", "--sigma", "1"]
UNCLEAR = {
    "both sigmas": (
        ["--id", "a", "--sigma", "1", "--sigma-column", "err"],
        "give either --sigma-column or --sigma for series 'a', not both",
    ),
    "twice": (["--id", "a", "--units", "mm", "--units", "m"], "--units given twice for series 'a'"),
    "incomplete": (
        ["--units", "mm", "--id", "a", "--value-column", "front"],
        "series 'a': give --observable, --coordinate-column, --coordinate-units, --sigma-column "
        "or --sigma",
    ),
    "same id": (
        [*COMPLETE, "--id", "a", "--value-column", "front", "--id", "a", "--value-column", "F"],
        "--id a given twice",
    ),
}


@pytest.mark.parametrize("case", list(UNCLEAR))
def test_cli_refuses_an_unclear_series_with_a_message(tmp_path, capsys, case):
    args, message = UNCLEAR[case]
    (path,), out = write_runs(tmp_path, RUNS[:1]), tmp_path / "bad.h5"
    try:
        code = cli_import([path], out, *args)
    except SystemExit as exit:  # argparse's own errors
        code = exit.code
    assert code == 2 and message in capsys.readouterr().err
    assert not out.exists()


def test_cli_append_of_several_series_writes_none_when_one_id_is_taken(tmp_path, capsys):
    (path,), out = write_runs(tmp_path, RUNS[:1]), tmp_path / "lab.h5"
    assert cli_import([path], out, *COMPLETE, "--id", "a", "--value-column", "front") == 0
    before = out.read_bytes()
    again = [*COMPLETE, "--append", "--id", "b", "--value-column", "front"]
    again += ["--id", "a", "--value-column", "F"]
    assert cli_import([path], out, *again) == 2
    assert "series/a exists; choose another --id" in capsys.readouterr().err
    assert out.read_bytes() == before


def test_cli_never_writes_over_one_of_its_csv_files(tmp_path, capsys):
    paths = write_runs(tmp_path, RUNS[:2])
    before = paths[1].read_bytes()
    args = [*COMPLETE, "--force", "--id", "a", "--value-column", "front"]
    assert cli_import(paths, paths[1], *args) == 2
    assert f"is the CSV file of run 2 {paths[1]} of this command" in capsys.readouterr().err
    assert paths[1].read_bytes() == before
