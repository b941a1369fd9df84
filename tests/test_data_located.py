"""Where a located series was measured (``Series.at``): required for a gauge, a section or a size
class, refused for every other observable, stored in the HDF5 file, imported with ``--at`` and
shown by ``jdem data show``. No simulation: each case well under a second."""

import re

import h5py
import numpy as np
import pytest

from jdem import cli
from jdem.data import DataError, MeasuredData, Series, read_measured, write_measured


def series(observable, at=None, units="m"):
    return Series(
        observable=observable,
        coordinate=[0.01, 0.02, 0.03],
        value=[0.004, 0.005, 0.007],
        sigma=5e-4,
        units=units,
        coordinate_units="s",
        at=at,
    )


def test_located_series_round_trip_with_their_places(tmp_path):
    located = {
        "gauge": series("water_depth", 0.3),
        "piv": series("surface_velocity", np.float64(0.45), units="m/s"),
        "fine": series("captured_volume", [0.002, 0.004], units="m^3"),
        "front": series("water_front"),
    }
    data = MeasuredData(title="flume", source="lab", series=located)
    path = tmp_path / "flume.h5"
    write_measured(path, data)
    back = read_measured(path)
    assert back == data
    assert back.series["gauge"].at == 0.3 and isinstance(back.series["gauge"].at, float)
    assert back.series["piv"].at == 0.45
    assert back.series["fine"].at == (0.002, 0.004)
    assert back.series["front"].at is None
    with h5py.File(path) as f:
        assert "at" not in f["series/front"].attrs
        np.testing.assert_array_equal(f["series/fine"].attrs["at"], [0.002, 0.004])


@pytest.mark.parametrize(
    "observable, at, units, message",
    [
        ("water_depth", None, "m", r"at = None: water_depth needs its place: the x \[m\] of the"),
        ("captured_volume", None, "m^3", r"at = None: .*\[d_min, d_max\) \[m\] of the class"),
        ("water_front", 0.3, "m", r"at = 0.3: water_front is not measured at a place"),
        ("water_depth", [0.1, 0.2], "m", r"at = \[0.1, 0.2\]: expected the x .*: one number"),
        ("water_depth", "left", "m", r"at = 'left': expected .*one number"),
        ("water_depth", True, "m", r"at = True: expected"),
        ("water_depth", float("nan"), "m", r"at = nan: must be finite"),
        ("captured_volume", 0.002, "m^3", r"at = 0.002: expected .*: two numbers"),
        ("captured_volume", [0.004, 0.002], "m^3", r"0 <= d_min < d_max"),
        ("captured_volume", [-0.001, 0.002], "m^3", r"0 <= d_min < d_max"),
    ],
)
def test_a_place_is_required_for_located_observables_and_refused_for_others(
    observable, at, units, message
):
    with pytest.raises(DataError, match=message):
        series(observable, at, units)


def test_the_reader_names_a_bad_place_in_the_file(tmp_path):
    path = tmp_path / "flume.h5"
    write_measured(
        path, MeasuredData(title="t", source="s", series={"g": series("water_depth", 0.3)})
    )
    with h5py.File(path, "a") as f:
        del f["series/g"].attrs["at"]
    with pytest.raises(DataError, match=r"series/g.attrs\['at'\] = None: water_depth needs"):
        read_measured(path)
    with h5py.File(path, "a") as f:
        f["series/g"].attrs["at"] = [1.0, 2.0, 3.0]
    with pytest.raises(DataError, match=r"series/g.attrs\['at'\] = .*expected one value"):
        read_measured(path)


def test_cli_imports_located_series_with_at_and_shows_their_places(tmp_path, capsys):
    csv = tmp_path / "run.csv"
    csv.write_text("t,h,V\n10,4,1.0\n20,5,1.5\n30,7,2.5\n")
    out = tmp_path / "flume.h5"
    common = ["data", "import", str(csv), "-o", str(out), "--source", "flume B"]
    common += ["--coordinate-column", "t", "--coordinate-units", "ms", "--sigma", "0.5"]
    code = cli.main(
        common
        + ["--id", "gauge", "--observable", "water_depth", "--value-column", "h"]
        + ["--units", "mm", "--at", "0.3"]
        + ["--id", "fine", "--observable", "captured_volume", "--value-column", "V"]
        + ["--units", "mL", "--at", "0.002,0.004"]
    )
    assert code == 0, capsys.readouterr().err
    data = read_measured(out)
    assert data.series["gauge"].at == 0.3 and data.series["fine"].at == (0.002, 0.004)
    np.testing.assert_allclose(data.series["fine"].value, [1e-6, 1.5e-6, 2.5e-6])
    capsys.readouterr()
    assert cli.main(["data", "show", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "gauge: water_depth against time, at 0.3 m (x [m] of the gauge), 3 points" in shown
    assert "at [0.002, 0.004) m ([d_min, d_max) [m] of the class)" in shown


@pytest.mark.parametrize(
    "extra, message",
    [
        ([], r"at \(--at\) = None: water_depth needs its place"),
        (["--at", "0.1,0.2"], r"at \(--at\) = \(0.1, 0.2\): expected the x"),
        (["--at", "x"], r"--at: x: expected X or D_MIN,D_MAX"),
        (["--at", "1,2,3"], r"--at: 1,2,3: expected X or D_MIN,D_MAX"),
    ],
)
def test_cli_refuses_a_missing_or_bad_place(tmp_path, capsys, extra, message):
    csv = tmp_path / "run.csv"
    csv.write_text("t,h\n10,4\n20,5\n")
    args = ["data", "import", str(csv), "-o", str(tmp_path / "x.h5"), "--source", "s"]
    args += ["--id", "g", "--observable", "water_depth", "--coordinate-column", "t"]
    args += ["--value-column", "h", "--units", "mm", "--coordinate-units", "ms", "--sigma", "1"]
    try:
        code = cli.main(args + extra)
    except SystemExit as exit:  # argparse refuses a malformed value itself
        code = exit.code
    assert code == 2
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "x.h5").exists()


def test_a_place_the_water_front_cannot_have_is_refused_on_import(tmp_path, capsys):
    csv = tmp_path / "run.csv"
    csv.write_text("t,h\n10,4\n20,5\n")
    args = ["data", "import", str(csv), "-o", str(tmp_path / "x.h5"), "--source", "s"]
    args += ["--id", "f", "--observable", "water_front", "--coordinate-column", "t", "--at", "1"]
    args += ["--value-column", "h", "--units", "mm", "--coordinate-units", "ms", "--sigma", "1"]
    assert cli.main(args) == 2
    assert "at (--at) = 1.0: water_front is not measured at a place" in capsys.readouterr().err
