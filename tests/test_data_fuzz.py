"""Property-based fuzzing of the measured-data loader and the CSV import (jdem.data).

Random and malformed CSV text, random cells under a valid header, and random changes to the
layout of a valid HDF5 file (deleted or retyped attributes and datasets, links, groups for
datasets): each loads, or raises a DataError (a ValueError) that names the file, the place (line
and column, or the path in the file) and the value, never another exception. A valid CSV
imported, written and read back keeps its values exactly (converted to SI units).
"""

import ast
import csv
import math
import re

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from jdem.data import (
    UNITS,
    DataError,
    MeasuredData,
    Series,
    import_csv,
    read_measured,
    scale_factor,
    summary,
    write_measured,
)

FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

FRONT = dict(observable="water_front", coordinate_column="t", value_column="front")
FRONT.update(sigma_column="err", units="mm", coordinate_units="ms")

CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(
        ["", " ", "nan", "-inf", "1e999", "0", "-0", "1_0", "0x10", "١٢", "1,5", '"3"']
    ),
    st.text(max_size=6),
)


def expect_clear(err: DataError, path) -> str:
    """The message of ``err``: it starts with the file and gives a reason."""
    message = str(err)
    assert isinstance(err, ValueError) and message.startswith(f"{path}: ") and len(message) > 20
    return message


@FUZZ
@given(st.text(max_size=400))
def test_any_csv_text_imports_or_raises_a_clear_data_error(tmp_path, text):
    path = tmp_path / "random.csv"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    try:
        import_csv(path, **FRONT)
    except DataError as err:
        expect_clear(err, path)


@st.composite
def csv_table(draw):
    """A header naming t, front, err (in a random order, with extra columns), random rows."""
    columns = draw(st.permutations(["t", "front", "err", "extra"]))
    rows = draw(st.lists(st.lists(CELLS, min_size=3, max_size=5), max_size=6))
    delimiter = draw(st.sampled_from([",", "\t", ";", " "]))
    return columns, rows, delimiter


CELL_ERROR = re.compile(r"line (\d+), column '(\w+)' = (.*?): ")


def cells_of(line: str, delimiter: str) -> list[str]:
    """The cells of one CSV line, as the CSV format defines them (stripped)."""
    cells = line.split() if delimiter == " " else next(csv.reader([line], delimiter=delimiter))
    return [c.strip() for c in cells]


def one_cell(cell: str, delimiter: str) -> bool:
    """True when ``cell`` stays one cell of one line (no line break or delimiter in it)."""
    whole = cell.split() == [cell] if delimiter == " " else delimiter not in cell
    return whole and len((cell + "x").splitlines()) == 1


@FUZZ
@given(csv_table())
def test_random_cells_import_exactly_or_the_error_names_line_column_and_cell(tmp_path, table):
    columns, rows, delimiter = table
    assume(all(one_cell(c, delimiter) for r in rows for c in r))
    lines = [delimiter.join(columns)] + [delimiter.join(r) for r in rows]
    path = tmp_path / "cells.csv"
    path.write_text("\n".join(lines) + "\n")
    try:
        s = import_csv(path, **FRONT)
    except DataError as err:
        message = expect_clear(err, path)
        cited = CELL_ERROR.search(message)
        if cited:  # the cell it quotes is the one at that line and column
            line, name, value = int(cited[1]), cited[2], ast.literal_eval(cited[3])
            assert cells_of(lines[line - 1], delimiter)[columns.index(name)] == value
        return
    data = [cells_of(x, delimiter) for x in lines[1:] if x.strip() and x.lstrip()[0] != "#"]
    for name, got, factor in (("t", s.coordinate, 1e-3), ("front", s.value, 1e-3)):
        want = [float(cells[columns.index(name)]) * factor for cells in data]
        np.testing.assert_array_equal(got, want)


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@st.composite
def measured_columns(draw):
    times = sorted(set(draw(st.lists(finite, min_size=1, max_size=12))))
    values = draw(st.lists(finite, min_size=len(times), max_size=len(times)))
    sigmas = draw(st.lists(st.floats(1e-9, 1e6), min_size=len(times), max_size=len(times)))
    units = draw(st.sampled_from([k for k, (si, _) in UNITS.items() if si == "m"]))
    coordinate_units = draw(st.sampled_from(["s", "ms"]))
    return times, values, sigmas, units, coordinate_units


@FUZZ
@given(measured_columns())
def test_a_valid_csv_survives_import_write_and_read_exactly(tmp_path, columns):
    times, values, sigmas, units, coordinate_units = columns
    path, out = tmp_path / "valid.csv", tmp_path / "valid.h5"
    rows = zip(times, values, sigmas, strict=True)
    path.write_text("t,front,err\n" + "".join(f"{t!r},{v!r},{e!r}\n" for t, v, e in rows))
    options = {**FRONT, "units": units, "coordinate_units": coordinate_units}
    s = import_csv(path, **options)
    write_measured(out, MeasuredData(title="fuzz", source="hypothesis", series={"front": s}))
    back = read_measured(out).series["front"]
    assert back == s
    value_factor, time_factor = UNITS[units][1], UNITS[coordinate_units][1]
    np.testing.assert_array_equal(back.coordinate, np.asarray(times) * time_factor)
    np.testing.assert_array_equal(back.value, np.asarray(values) * value_factor)
    np.testing.assert_array_equal(back.sigma, np.asarray(sigmas) * value_factor)


def good_data():
    front = Series(
        observable="water_front",
        coordinate=[0.0, 0.05, 0.1],
        value=[0.06, 0.08, 0.12],
        sigma=0.002,
        units="m",
        coordinate_units="s",
    )
    profile = Series(
        observable="deposit_height",
        coordinate=[0.1, 0.12],
        value=[0.03, 0.025],
        sigma=0.001,
        units="1",
        coordinate_units="m",
        time=0.6,
        value_scale="L",
    )
    return MeasuredData(
        title="twin",
        source="jdem synth",
        synthetic=True,
        truth={"water.eta_w": 2000.0},
        series={"front": front, "profile": profile},
    )


ROOT_ATTRS = ["format", "format_version", "title", "source", "synthetic", "truth", "notes", "scene"]
SERIES_ATTRS = [
    "observable",
    "coordinate_name",
    "time",
    "source",
    "value_scale",
    "coordinate_scale",
]


def attrs_of(name: str) -> list[str]:
    """The attributes the reader reads on object ``name`` ("" the root)."""
    if not name:
        return ROOT_ATTRS
    return SERIES_ATTRS if name.count("/") == 1 else ["units"]


ATTR_VALUES = st.one_of(
    st.text(max_size=8),
    st.binary(max_size=6),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(),
    st.booleans(),
    st.sampled_from(["jdem-measured-data", "water_front", "x", "time", "L", "m", "1", "{}", "[[["]),
    st.lists(st.floats(), min_size=1, max_size=3).map(np.array),
    st.lists(st.binary(max_size=3), min_size=1, max_size=2).map(np.array),
    st.just(h5py.Empty("f8")),
)

DATASETS = st.one_of(
    st.lists(st.floats(), max_size=4).map(lambda v: np.array(v, dtype="f8")),
    st.lists(st.floats(allow_nan=False, width=32), min_size=1, max_size=4).map(
        lambda v: np.array(v, dtype="f4")
    ),
    st.lists(st.integers(-(2**31), 2**31 - 1), max_size=4).map(lambda v: np.array(v, dtype="i4")),
    st.lists(st.booleans(), min_size=1, max_size=3).map(np.array),
    st.floats().map(lambda v: np.array(v)),
    st.lists(st.floats(), min_size=2, max_size=2).map(lambda v: np.array([v, v])),
    st.lists(st.complex_numbers(), min_size=1, max_size=3).map(np.array),
    st.lists(st.binary(max_size=3), min_size=1, max_size=3).map(np.array),
)


@st.composite
def change(draw, names):
    """One random change to a file whose objects are ``names`` (and the root, "")."""
    name = draw(st.sampled_from(["", *names]))
    kind = draw(st.sampled_from(["attr", "attr", "del attr", "delete", "dataset", "link", "group"]))
    if kind == "attr":
        return kind, name, draw(st.sampled_from(attrs_of(name))), draw(ATTR_VALUES)
    if kind == "del attr":
        return kind, name, draw(st.sampled_from(attrs_of(name))), None
    if kind == "dataset":
        return kind, name, None, draw(DATASETS)
    if kind == "link":
        target = draw(st.sampled_from(["/nowhere", "/series", "/series/front/value", "ext"]))
        return kind, name, None, target
    return kind, name, None, None


def apply(f, kind, name, key, value, elsewhere):
    obj = f[name] if name else f
    if kind == "attr":
        obj.attrs[key] = value
    elif kind == "del attr" and key in obj.attrs:
        del obj.attrs[key]
    elif kind in ("delete", "dataset", "link", "group") and name:
        del f[name]
        if kind == "dataset":
            f[name] = value
        elif kind == "group":
            f.create_group(name)
        elif kind == "link":
            ext = h5py.ExternalLink(str(elsewhere), "/series")
            f[name] = ext if value == "ext" else h5py.SoftLink(value)


NAMES = ["series", "series/front", "series/profile"]
NAMES += [f"series/{s}/{d}" for s in ("front", "profile") for d in ("coordinate", "value", "sigma")]


@settings(FUZZ, max_examples=300)
@given(st.lists(change(NAMES), min_size=1, max_size=3))
def test_a_randomly_changed_file_loads_or_raises_a_clear_data_error(tmp_path, changes):
    path, elsewhere = tmp_path / "changed.h5", tmp_path / "elsewhere.h5"
    write_measured(path, good_data())
    if not elsewhere.exists():
        write_measured(elsewhere, good_data())
    with h5py.File(path, "a") as f:
        for kind, name, key, value in changes:
            if name and name not in f:  # deleted by an earlier change
                continue
            try:
                apply(f, kind, name, key, value, elsewhere)
            except (TypeError, ValueError, OSError, KeyError):
                pass  # h5py refuses to store this change: nothing to load
    try:
        data = read_measured(path)
    except DataError as err:
        expect_clear(err, path)
        return
    assert summary(data) and all(math.isfinite(v) for s in data.series.values() for v in s.sigma)
    assert all((s.sigma > 0).all() for s in data.series.values())


@pytest.mark.parametrize("formula", ["-" * 10_000 + "L", "(" * 300 + "L" + ")" * 300])
def test_a_crafted_scale_in_a_file_is_a_clear_error(tmp_path, formula):
    path = tmp_path / "scale.h5"
    write_measured(path, good_data())
    with h5py.File(path, "a") as f:
        f["series/profile"].attrs["value_scale"] = formula
    with pytest.raises(DataError, match=r"profile\.attrs\['value_scale'\] = .*characters"):
        read_measured(path)


LEAF = st.one_of(
    st.sampled_from(["L", "g"]), st.floats(0, 10).map(repr), st.integers(-3, 3).map(str)
)
FORMULA = st.recursive(
    LEAF,
    lambda e: st.one_of(
        st.tuples(e, st.sampled_from("+-*/"), e).map(lambda t: f"({t[0]}{t[1]}{t[2]})"),
        st.tuples(e, e).map(lambda t: f"({t[0]})**({t[1]})"),
        e.map(lambda x: f"-{x}"),
        e.map(lambda x: f"sqrt({x})"),
    ),
    max_leaves=8,
)


@settings(FUZZ, max_examples=300)
@given(
    st.one_of(FORMULA, st.text(alphabet="L g 0123456789.+-*/()sqrt_e", max_size=300)),
    st.floats(-10, 10),
    st.floats(-10, 10),
)
def test_any_scale_formula_is_a_series_or_a_data_error_and_a_positive_factor(formula, L, g):
    try:
        Series(**{**vars_of(good_data().series["profile"]), "value_scale": formula})
    except DataError as err:
        assert str(err).startswith("value_scale = ")
        return
    try:
        factor = scale_factor(formula, L=L, g=g)
    except DataError as err:
        assert str(err).startswith("scale ")
        return
    assert isinstance(factor, float) and math.isfinite(factor) and factor > 0


def vars_of(s: Series) -> dict:
    return {k: getattr(s, k) for k in s.__dataclass_fields__}
