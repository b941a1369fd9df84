"""Measured-data files (jdem.data, docs/DATA.md): round trip, every bad file named, CSV, CLI.

No simulation: these are file-format checks, each well under a second.
"""

import math
import re
import shlex
from pathlib import Path

import h5py
import numpy as np
import pytest

from jdem import cli, observe
from jdem.data import (
    COORDINATE_UNITS,
    OBSERVABLES,
    DataError,
    MeasuredData,
    Series,
    import_csv,
    read_measured,
    scale_factor,
    scale_symbols,
    write_measured,
)

ROOT = Path(__file__).resolve().parents[1]
KO_H5 = ROOT / "calibration/data/koshizuka_oka_1996.h5"
KO_CSV = ROOT / "calibration/data/koshizuka_oka_1996.csv"
KO_PUBLISHED = [
    (0.0, 1.000),
    (0.381, 1.111),
    (0.769, 1.252),
    (1.153, 1.505),
    (1.537, 1.892),
    (1.935, 2.241),
    (2.323, 2.615),
    (2.719, 3.003),
    (3.096, 3.624),
]
"""(T, Z) of Koshizuka & Oka (1996) as digitised in PySPH pysph/examples/db_exp_data.py."""


def front(**changes):
    d = dict(
        observable="water_front",
        coordinate=[0.0, 0.05, 0.1, 0.15],
        value=[0.06, 0.08, 0.12, 0.17],
        sigma=[0.002, 0.002, 0.003, 0.004],
        units="m",
        coordinate_units="s",
    )
    return Series(**{**d, **changes})


def profile():
    return Series(
        observable="deposit_height",
        coordinate=[0.1, 0.12, 0.14],
        value=[0.03, 0.025, 0.0],
        sigma=0.001,
        units="m",
        coordinate_units="m",
        time=0.6,
        source="laser profilometer, run 3",
    )


def synthetic():
    return MeasuredData(
        title="twin experiment",
        source="jdem synth sabo_dam_seed --noise 0.01",
        synthetic=True,
        truth={"water.eta_w": 2000.0, "contact.gravel-gravel.mu": 0.5},
        scene="sabo_dam_seed",
        notes="noise at the packing-to-packing spread",
        series={"front": front(), "deposit_height_t0.60": profile()},
    )


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "good.h5"
    write_measured(path, synthetic())
    return path


def test_round_trip_is_equal_and_every_dataset_has_units(good):
    data = read_measured(good)
    assert data == synthetic()
    assert list(data.series) == ["front", "deposit_height_t0.60"]  # the order written
    assert data.series["front"] != data.series["deposit_height_t0.60"]
    with h5py.File(good, "r") as f:
        assert f.attrs["format"] == "jdem-measured-data" and f.attrs["format_version"] == 1
        for g in f["series"].values():
            assert all(ds.attrs["units"] for ds in g.values())
        assert f["series/deposit_height_t0.60"].attrs["time"] == 0.6
    assert not data.series["front"].sigma.flags.writeable


def test_observables_are_the_capture_profiles_in_their_units():
    for obs in OBSERVABLES.values():
        assert obs.units == observe.PROFILE_UNITS[obs.profile]
        assert obs.coordinate_name in COORDINATE_UNITS


def test_measured_data_needs_no_truth_and_scalar_sigma_broadcasts():
    s = front(sigma=0.002)
    np.testing.assert_array_equal(s.sigma, np.full(4, 0.002))
    data = MeasuredData(title="lab", source="flume A", series={"front": s})
    assert not data.synthetic and data.truth is None and data.scene is None


def edit(path, fn):
    with h5py.File(path, "a") as f:
        fn(f)


def replace_ds(name, values, units="m"):
    def fn(f):
        del f[name]
        f[name] = np.asarray(values, float)
        f[name].attrs["units"] = units

    return fn


def set_attr(obj, key, value):
    return lambda f: f[obj].attrs.__setitem__(key, value)


def del_attr(obj, key):
    return lambda f: f[obj].attrs.__delitem__(key)


BAD_FILES = {
    "no format": (del_attr("/", "format"), r"\.attrs\['format'\] = None: not a jdem measured"),
    "run file": (
        lambda f: (f.attrs.__delitem__("format"), f.create_group("frames")),
        r"\.attrs\['format'\] = None: a jdem run file",
    ),
    "newer version": (set_attr("/", "format_version", 2), r"'format_version'\] = 2: .*upgrade"),
    "no title": (del_attr("/", "title"), r"\.attrs\['title'\] is missing"),
    "empty source": (set_attr("/", "source", " "), r"\.attrs\['source'\] = ' ': must not be empty"),
    "synthetic without truth": (
        del_attr("/", "truth"),
        r"\.attrs\['truth'\] = None: synthetic data needs its truth",
    ),
    "truth not JSON": (
        set_attr("/", "truth", "{eta: 1"),
        r"\.attrs\['truth'\] = '\{eta: 1': not JSON",
    ),
    "truth not a number": (
        set_attr("/", "truth", '{"water.eta_w": "big"}'),
        r"\.attrs\['truth'\]\['water.eta_w'\] = 'big': expected a finite number",
    ),
    "no series group": (lambda f: f.__delitem__("series"), r"group series/ is missing"),
    "no observable": (
        del_attr("series/front", "observable"),
        r"series/front\.attrs\['observable'\] is missing",
    ),
    "unknown observable": (
        set_attr("series/front", "observable", "water_frnt"),
        r"series/front\.attrs\['observable'\] = 'water_frnt': unknown \(did you mean 'water_front'",
    ),
    "wrong coordinate name": (
        set_attr("series/front", "coordinate_name", "x"),
        r"series/front\.attrs\['coordinate_name'\] = 'x': water_front is measured against 'time'",
    ),
    "profile without time": (
        del_attr("series/deposit_height_t0.60", "time"),
        r"series/deposit_height_t0\.60\.attrs\['time'\] = None: a deposit profile needs",
    ),
    "no sigma": (lambda f: f.__delitem__("series/front/sigma"), r"series/front/sigma is missing"),
    "wrong lengths": (
        replace_ds("series/front/sigma", [0.1, 0.1, 0.1]),
        r"series/front/sigma = 'length 3': coordinate has length 4",
    ),
    "NaN sigma": (
        replace_ds("series/front/sigma", [0.1, 0.1, np.nan, 0.1]),
        r"series/front/sigma\[2\] = nan: must be finite",
    ),
    "zero sigma": (
        replace_ds("series/front/sigma", [0.1, 0.0, 0.1, 0.1]),
        r"series/front/sigma\[1\] = 0\.0: must be > 0",
    ),
    "infinite value": (
        replace_ds("series/front/value", [0.1, np.inf, 0.1, 0.1]),
        r"series/front/value\[1\] = inf: must be finite",
    ),
    "decreasing coordinate": (
        replace_ds("series/front/coordinate", [0.0, 0.1, 0.05, 0.2], "s"),
        r"series/front/coordinate\[2\] = 0\.05: not strictly increasing \(after 0\.1\)",
    ),
    "no units": (
        del_attr("series/front/value", "units"),
        r"series/front/value\.attrs\['units'\] is missing",
    ),
    "non-SI units": (
        set_attr("series/front/value", "units", "mm"),
        r"series/front/value\.attrs\['units'\] = 'mm': stored in 'm'",
    ),
    "sigma in other units": (
        set_attr("series/front/sigma", "units", "mm"),
        r"series/front/sigma\.attrs\['units'\] = 'mm': sigma is in the value's units, 'm'",
    ),
    "bad scale formula": (
        lambda f: f["series/front"].attrs.update(value_scale="__import__('os').name"),
        r"series/front\.attrs\['value_scale'\] = \"__import__\('os'\)\.name\": only numbers",
    ),
    "text dataset": (
        lambda f: (
            f.__delitem__("series/front/value"),
            f.create_dataset("series/front/value", data="x"),
        ),
        r"series/front/value has dtype object: expected numbers",
    ),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_file_is_refused_naming_file_place_and_value(good, case):
    change, message = BAD_FILES[case]
    edit(good, change)
    with pytest.raises(DataError, match=message) as err:
        read_measured(good)
    assert str(err.value).startswith(f"{good}: ")


def test_missing_truncated_and_non_hdf5_files(tmp_path, good):
    with pytest.raises(DataError, match=r"nothing\.h5: no such file"):
        read_measured(tmp_path / "nothing.h5")
    text = tmp_path / "data.h5"
    text.write_text("t,front\n0,1\n")
    with pytest.raises(DataError, match=r"data\.h5: not a readable HDF5 file"):
        read_measured(text)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DataError, match=r"cut\.h5: not a readable HDF5 file .*truncated"):
        read_measured(cut)


def test_a_bad_series_cannot_be_made_or_written():
    with pytest.raises(DataError, match=r"^sigma\[1\] = 0\.0: must be > 0"):
        front(sigma=[1, 0, 1, 1])
    with pytest.raises(DataError, match=r"time = 0\.5: only a profile along x has a time"):
        front(time=0.5)
    with pytest.raises(DataError, match=r"units = 'mm': stored in 'm'.*convert cm, mm"):
        front(units="mm")
    with pytest.raises(DataError, match=r"truth = None: synthetic data needs its truth"):
        MeasuredData(title="t", source="s", synthetic=True, series={"a": front()})
    with pytest.raises(DataError, match=r"series id = 'a/b': a non-empty name without '/'"):
        MeasuredData(title="t", source="s", series={"a/b": front()})


def dimensionless_front():
    t, z = np.transpose(KO_PUBLISHED)
    return Series(
        observable="water_front",
        coordinate=t,
        value=z,
        sigma=0.05,
        units="1",
        coordinate_units="1",
        value_scale="L",
        coordinate_scale="sqrt(L/(2*g))",
    )


def test_dimensionless_series_becomes_metres_and_seconds_for_a_chosen_L():
    s = dimensionless_front()
    assert s.dimensionless and scale_symbols(s.coordinate_scale) == ["L", "g"]
    d = s.dimensional(L=0.062, g=9.81)
    assert not d.dimensionless and (d.units, d.coordinate_units) == ("m", "s")
    np.testing.assert_allclose(d.value, s.value * 0.062)
    np.testing.assert_allclose(d.sigma, 0.05 * 0.062)
    np.testing.assert_allclose(d.coordinate, s.coordinate * math.sqrt(0.062 / (2 * 9.81)))
    assert s.scaled(value_scale=2.0).coordinate_units == "1"
    with pytest.raises(DataError, match=r"needs g: give g=\.\.\."):
        s.dimensional(L=0.062)
    with pytest.raises(DataError, match=r"value_scale = 2\.0: the value is already in SI units"):
        d.scaled(value_scale=2.0)
    with pytest.raises(DataError, match=r"= -1\.0: must be finite, > 0"):
        scale_factor("-L", L=1.0)
    with pytest.raises(DataError, match=r"value_scale = 'L\.real': only numbers"):
        Series(**{**{k: getattr(s, k) for k in s.__dataclass_fields__}, "value_scale": "L.real"})


def write(tmp_path, text, name="lab.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


LAB = """# flume B, ultrasonic gauge
# time [ms], front [mm]
t, front, err
0, 62, 2
50, 80, 2

100, 121, 3
"""


def test_csv_import_converts_units_and_skips_comments(tmp_path):
    s = import_csv(
        write(tmp_path, LAB),
        observable="water_front",
        coordinate_column="t",
        value_column="front",
        sigma_column="err",
        units="mm",
        coordinate_units="ms",
    )
    np.testing.assert_allclose(s.coordinate, [0.0, 0.05, 0.1])
    np.testing.assert_allclose(s.value, [0.062, 0.080, 0.121])
    np.testing.assert_allclose(s.sigma, [0.002, 0.002, 0.003])
    assert (s.units, s.coordinate_units) == ("m", "s")
    spaced = write(tmp_path, "x h\n0.1 30\n0.2 20\n", "profile.txt")
    kwargs = dict(observable="deposit_height", coordinate_column="x", value_column="h")
    p = import_csv(spaced, **kwargs, sigma=1.0, units="mm", coordinate_units="m", time=0.6)
    assert p.time == 0.6 and p.coordinate_name == "x"
    with pytest.raises(DataError, match=r"profile\.txt: time \(--time\) = None: a deposit profile"):
        import_csv(spaced, **kwargs, sigma=1.0, units="mm", coordinate_units="m")
    np.testing.assert_allclose(p.sigma, 1e-3)


BAD_CSV = {
    "missing column": (
        LAB,
        {"value_column": "frnt"},
        r"no column 'frnt' \(did you mean 'front'\?\)",
    ),
    "non-numeric cell": (
        LAB.replace("80", "8O"),
        {},
        r"lab\.csv: line 5, column 'front' = '8O': not a number",
    ),
    "empty cell": (LAB.replace("0, 62", "0, "), {}, r"line 4, column 'front' = '': empty cell"),
    "short row": (LAB.replace("50, 80, 2", "50, 80"), {}, r"line 5 has 2 cells; the header has 3"),
    "decreasing": (
        LAB.replace("100, 121", "40, 121"),
        {},
        r"line 7, column 't' = '40': not strictly increasing",
    ),
    "zero sigma": (LAB.replace("80, 2", "80, 0"), {}, r"line 5, column 'err' = '0': must be > 0"),
    "constant zero sigma": (
        LAB,
        {"sigma_column": None, "sigma": 0.0},
        r"lab\.csv: sigma = 0\.0: must be > 0",
    ),
    "both sigmas": (LAB, {"sigma": 1.0}, r"either a sigma column or a constant sigma"),
    "unknown units": (LAB, {"units": "inch"}, r"units = 'inch': unknown units; known: 1, %, m"),
    "wrong units": (LAB, {"units": "N"}, r"units = 'N': this column is in 'm'"),
    "dimensionless without scale": (LAB, {"units": "1"}, r"units = '1': this column is in 'm'"),
    "repeated column": (
        LAB.replace("t, front, err", "t, front, t"),
        {},
        r"line 3: column names \['t'\] repeat",
    ),
    "no rows": ("# nothing\nt,front,err\n", {}, r"no data rows after the header"),
}


@pytest.mark.parametrize("case", list(BAD_CSV))
def test_bad_csv_names_line_and_column(tmp_path, case):
    text, changes, message = BAD_CSV[case]
    kwargs = dict(
        observable="water_front",
        coordinate_column="t",
        value_column="front",
        sigma_column="err",
        units="mm",
        coordinate_units="ms",
    )
    with pytest.raises(DataError, match=message):
        import_csv(write(tmp_path, text), **{**kwargs, **changes})


def import_args(csv, out, *extra):
    return ["data", "import", str(csv), "-o", str(out), "--observable", "water_front",
            "--coordinate-column", "t", "--value-column", "front", "--units", "mm",
            "--coordinate-units", "ms", *extra]  # fmt: skip


def test_cli_import_append_and_show(tmp_path, capsys):
    csv, out = write(tmp_path, LAB), tmp_path / "lab.h5"
    args = import_args(csv, out, "--id", "front", "--sigma-column", "err", "--source", "flume B")
    assert cli.main(args + ["--title", "flume B, run 3"]) == 0
    more = import_args(csv, out, "--id", "front2", "--sigma", "1", "--source", "gauge 2")
    assert cli.main(more + ["--append"]) == 0
    capsys.readouterr()
    assert cli.main(["data", "show", str(out), "--values"]) == 0
    shown = capsys.readouterr().out
    assert "title:     flume B, run 3" in shown and "synthetic: no (measured)" in shown
    assert "front: water_front against time, 3 points" in shown
    assert (
        "front2: water_front against time, 3 points" in shown and "\n    source: gauge 2\n" in shown
    )
    assert re.search(r"value +0\.062 \.\. 0\.121 \[m\]", shown)
    assert read_measured(out).series["front2"].sigma[0] == 1e-3


def test_cli_errors_exit_2_with_a_message_and_no_traceback(tmp_path, capsys):
    csv, out = write(tmp_path, LAB), tmp_path / "lab.h5"
    base = import_args(csv, out, "--id", "front", "--sigma", "2")
    assert cli.main(base) == 2
    assert "a new data file needs --source" in capsys.readouterr().err
    assert cli.main(base + ["--source", "flume B"]) == 0
    assert cli.main(base + ["--source", "flume B"]) == 2
    assert "lab.h5: exists; give --append" in capsys.readouterr().err
    assert cli.main(base + ["--append"]) == 2
    assert "series/front exists; choose another --id" in capsys.readouterr().err
    edit(out, set_attr("series/front/sigma", "units", "mm"))
    assert cli.main(["data", "show", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"jdem: data error: {out}: series/front/sigma.attrs['units'] = 'mm'")
    assert "Traceback" not in err
    assert cli.main(["data", "show", str(tmp_path / "none.h5")]) == 2
    assert "none.h5: no such file" in capsys.readouterr().err


def test_shipped_koshizuka_oka_front_equals_the_published_pairs():
    data = read_measured(KO_H5)
    assert not data.synthetic and data.truth is None
    assert "Koshizuka" in data.source and "db_exp_data.py" in data.source
    assert "sigma = 0.05" in data.notes
    (s,) = data.series.values()
    assert (s.observable, s.units, s.coordinate_units) == ("water_front", "1", "1")
    assert (s.value_scale, s.coordinate_scale) == ("L", "sqrt(L/(2*g))")
    np.testing.assert_array_equal(np.transpose([s.coordinate, s.value]), KO_PUBLISHED)
    np.testing.assert_array_equal(s.sigma, 0.05)


def test_shipped_file_is_rebuilt_by_the_readme_command(tmp_path):
    readme = (ROOT / "calibration/data/README.md").read_text()
    block = re.search(r"```sh\n(jdem data import .*?)```", readme, re.S).group(1)
    args = shlex.split(block.replace("\\\n", " "))[1:]
    args[args.index("-o") + 1] = str(tmp_path / "ko.h5")
    assert args[2] == str(KO_CSV.relative_to(ROOT))
    args[2] = str(KO_CSV)
    assert cli.main(args) == 0
    assert read_measured(tmp_path / "ko.h5") == read_measured(KO_H5)
