"""Measured data: the HDF5 format of ``calibration/data/*.h5``, its reader, writer and CSV import.

One file holds the measurements of one experiment (docs/DATA.md)::

  /                  attrs: format = "jdem-measured-data", format_version = 1, title, source,
                            synthetic (bool), truth (JSON; synthetic data only), scene (optional),
                            notes, jdem_version
  series/<id>/       attrs: observable, coordinate_name ("time" or "x"), time [s] (deposit
                            profiles only), source (optional), value_scale, coordinate_scale
                            (optional: dimensionless series)
      coordinate     (n,)  s or m (or 1)   strictly increasing
      value          (n,)  the observable's units (or 1)
      sigma          (n,)  as value; finite, > 0: one standard deviation of each value

Every dataset has a ``units`` attribute. Values are stored in the observable's SI units
(:data:`OBSERVABLES`), or dimensionless ("1") with a scale formula on the group such as
``value_scale = "L"`` and ``coordinate_scale = "sqrt(L/(2*g))"``: the factor [SI units per stored
unit] that turns the stored numbers into the observable's units, evaluated for the symbols the fit
chooses (:meth:`Series.dimensional`). Every error is a :class:`DataError` naming the file, the
place in it (``series/front/sigma[3]``, ``series/front.attrs['observable']``), the value and what
to do.
"""

from __future__ import annotations

import ast
import csv
import dataclasses
import difflib
import json
import math
import operator
import os
import textwrap
from pathlib import Path

import h5py
import numpy as np

from jdem.observe import OBSERVABLES, Observable  # noqa: F401  (re-exported)

FORMAT = "jdem-measured-data"
FORMAT_VERSION = 1


class DataError(ValueError):
    """A measured-data file, CSV or value is invalid: the message names where, the value and why."""


COORDINATE_UNITS = {"time": "s", "x": "m"}
"""Stored (SI) units of each coordinate."""

UNITS = {
    "1": ("1", 1.0),
    "%": ("1", 0.01),
    "m": ("m", 1.0),
    "cm": ("m", 1e-2),
    "mm": ("m", 1e-3),
    "s": ("s", 1.0),
    "ms": ("s", 1e-3),
    "m^3": ("m^3", 1.0),
    "L": ("m^3", 1e-3),
    "mL": ("m^3", 1e-6),
    "cm^3": ("m^3", 1e-6),
    "N": ("N", 1.0),
    "mN": ("N", 1e-3),
    "kN": ("N", 1e3),
}
"""Units :func:`import_csv` accepts: name -> (stored SI units, factor to them)."""


# --- scale formulas ------------------------------------------------------------------------

_BINARY = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_FUNCTIONS = {"sqrt": math.sqrt}


def _scale_tree(expression: str) -> ast.AST:
    """The parsed formula; ValueError naming what is not allowed."""
    try:
        tree = ast.parse(expression, mode="eval").body
    except SyntaxError as err:
        raise ValueError(f"not a formula ({err.msg})") from None
    for node in ast.walk(tree):
        ok = isinstance(node, ast.BinOp | ast.UnaryOp | ast.Name | ast.Load | ast.Call)
        ok = ok or isinstance(node, tuple(_BINARY) + (ast.USub, ast.UAdd))
        ok = ok or (isinstance(node, ast.Constant) and type(node.value) in (int, float))
        if isinstance(node, ast.Call):
            ok = isinstance(node.func, ast.Name) and node.func.id in _FUNCTIONS
            ok = ok and len(node.args) == 1 and not node.keywords
        if not ok:
            raise ValueError(
                "only numbers, symbols, + - * / ** and sqrt(...) are allowed, e.g. 'sqrt(L/(2*g))'"
            )
    return tree


def scale_symbols(expression: str) -> list[str]:
    """The symbols a scale formula needs, sorted ("sqrt(L/(2*g))" -> ["L", "g"])."""
    tree = _scale_tree(expression)
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} - set(_FUNCTIONS)
    return sorted(names)


def scale_factor(expression: str, **symbols: float) -> float:
    """Evaluate a scale formula for the given symbols (e.g. L [m], g [m/s^2]); must be > 0."""
    tree = _scale_tree(expression)
    missing = [s for s in scale_symbols(expression) if s not in symbols]
    if missing:
        raise DataError(
            f"scale {expression!r} needs {', '.join(missing)}: give "
            f"{', '.join(f'{s}=...' for s in missing)} (in SI units)"
        )

    def ev(node):
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return float(symbols[node.id])
        if isinstance(node, ast.UnaryOp):
            return -ev(node.operand) if isinstance(node.op, ast.USub) else ev(node.operand)
        if isinstance(node, ast.Call):
            return _FUNCTIONS[node.func.id](ev(node.args[0]))
        return _BINARY[type(node.op)](ev(node.left), ev(node.right))

    try:
        value = ev(tree)
    except (ValueError, ZeroDivisionError, OverflowError) as err:
        raise DataError(f"scale {expression!r} with {symbols}: {err}") from None
    if not (math.isfinite(value) and value > 0):
        raise DataError(f"scale {expression!r} with {symbols} = {value!r}: must be finite, > 0")
    return value


# --- the data classes ----------------------------------------------------------------------


class _FieldError(DataError):
    """A bad field of a Series or MeasuredData; readers relocate it to the file, row or option."""

    def __init__(self, field, value, why, index=None):
        value = value.item() if isinstance(value, np.generic) else value
        self.field, self.value, self.why, self.index = field, value, why, index
        at = "" if index is None else f"[{index}]"
        super().__init__(f"{field}{at} = {value!r}: {why}")


def _text(field, value, required=False):
    if not isinstance(value, str):
        raise _FieldError(field, value, "expected a string")
    if required and not value.strip():
        raise _FieldError(field, value, "must not be empty")
    return value


def _array(field, value, length=None):
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise _FieldError(field, value, f"expected numbers ({err})") from None
    if a.ndim == 0 and length is not None:
        a = np.full(length, float(a))
    if a.ndim != 1 or len(a) == 0:
        raise _FieldError(field, f"shape {a.shape}", "expected a 1-D array of at least one value")
    if length is not None and len(a) != length:
        raise _FieldError(field, f"length {len(a)}", f"coordinate has length {length}; must match")
    bad = np.flatnonzero(~np.isfinite(a))
    if len(bad):
        raise _FieldError(field, a[bad[0]], "must be finite", bad[0])
    a.setflags(write=False)
    return a


def _stored_units(field, units, si, scale, scale_field):
    """Check ``units`` against the SI units ``si`` (or "1" with a scale formula)."""
    _text(field, units)
    if scale is not None:
        try:
            _scale_tree(_text(scale_field, scale, required=True))
        except ValueError as err:
            raise _FieldError(scale_field, scale, str(err)) from None
        if units != "1":
            raise _FieldError(field, units, f"a series with {scale_field} is stored as '1'")
    elif units != si:
        convert = ", ".join(k for k, (v, _) in UNITS.items() if v == si and k != si)
        raise _FieldError(
            field,
            units,
            f"stored in {si!r} (or '1' with a {scale_field} formula); convert the numbers"
            + (f" (import_csv / `jdem data import` convert {convert})" if convert else ""),
        )


def _increasing(coordinate):
    step = np.flatnonzero(np.diff(coordinate) <= 0)
    if len(step):
        i = step[0] + 1
        raise _FieldError(
            "coordinate",
            coordinate[i],
            f"not strictly increasing (after {float(coordinate[i - 1])!r}); sort the points or "
            "remove repeated ones",
            i,
        )
    return coordinate


def _profile_time(coordinate_name, time):
    """The time [s] of a profile along x; None for a time series."""
    if coordinate_name != "x":
        if time is not None:
            raise _FieldError(
                "time", time, "only a profile along x has a time; a time series has none"
            )
        return None
    if isinstance(time, bool) or not isinstance(time, int | float | np.number):
        raise _FieldError(
            "time", time, "a deposit profile needs the time it was measured [s], a number"
        )
    if not (math.isfinite(time) and time >= 0):
        raise _FieldError("time", time, "must be finite and >= 0 [s]")
    return float(time)


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class Series:
    """One measured series: ``value`` ± ``sigma`` against ``coordinate``.

    Attributes:
      observable: a key of :data:`OBSERVABLES` (e.g. "water_front").
      coordinate: (n,) strictly increasing times [s] or positions x [m] (``coordinate_units``).
      value: (n,) the measurements, in ``units``.
      sigma: (n,) one standard deviation of each value, finite and > 0, in ``units``; a scalar
        is broadcast.
      units: the observable's SI units (OBSERVABLES[observable].units), or "1" with
        ``value_scale``.
      coordinate_units: "s" for time, "m" for x, or "1" with ``coordinate_scale``.
      coordinate_name: "time" or "x"; default the observable's (deposit_height: "x").
      time: when a deposit profile was measured [s]; only for coordinate_name "x".
      source: where this series comes from, if not from the file's source ("" otherwise).
      value_scale, coordinate_scale: scale formulas of a dimensionless series, e.g. "L" and
        "sqrt(L/(2*g))": the factor [SI units per stored unit]; see :meth:`dimensional`.
    """

    observable: str
    coordinate: np.ndarray
    value: np.ndarray
    sigma: np.ndarray
    units: str
    coordinate_units: str
    coordinate_name: str | None = None
    time: float | None = None
    source: str = ""
    value_scale: str | None = None
    coordinate_scale: str | None = None

    def __post_init__(self):
        obs = OBSERVABLES.get(self.observable)
        if obs is None:
            close = difflib.get_close_matches(str(self.observable), list(OBSERVABLES), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _FieldError(
                "observable", self.observable, f"unknown{hint}; known: {', '.join(OBSERVABLES)}"
            )
        name = obs.coordinate_name if self.coordinate_name is None else self.coordinate_name
        if name != obs.coordinate_name:
            raise _FieldError(
                "coordinate_name",
                name,
                f"{self.observable} is measured against {obs.coordinate_name!r}",
            )
        coordinate = _increasing(_array("coordinate", self.coordinate))
        value = _array("value", self.value, len(coordinate))
        sigma = _array("sigma", self.sigma, len(coordinate))
        if np.any(sigma <= 0):
            i = np.flatnonzero(sigma <= 0)[0]
            raise _FieldError("sigma", sigma[i], "must be > 0 (one standard deviation)", i)
        _stored_units("units", self.units, obs.units, self.value_scale, "value_scale")
        _stored_units(
            "coordinate_units",
            self.coordinate_units,
            COORDINATE_UNITS[name],
            self.coordinate_scale,
            "coordinate_scale",
        )
        _text("source", self.source)
        checked = dict(coordinate_name=name, coordinate=coordinate, value=value, sigma=sigma)
        checked["time"] = _profile_time(name, self.time)
        for key, v in checked.items():
            object.__setattr__(self, key, v)

    def __len__(self) -> int:
        return len(self.coordinate)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Series):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name))
            if isinstance(getattr(self, f.name), np.ndarray)
            else getattr(self, f.name) == getattr(other, f.name)
            for f in dataclasses.fields(self)
        )

    __hash__ = None

    @property
    def dimensionless(self) -> bool:
        """True when a scale formula still has to be applied (:meth:`dimensional`)."""
        return self.value_scale is not None or self.coordinate_scale is not None

    def scaled(self, value_scale: float | None = None, coordinate_scale: float | None = None):
        """This series in SI units, given numeric scale factors [SI units per stored unit].

        ``value_scale`` multiplies value and sigma, ``coordinate_scale`` the coordinate; each
        applies only to an axis stored dimensionless (with a formula), which it then converts
        to the observable's units. An axis without a factor is left as it is.
        """
        changes = {}
        for axis, factor, formula in (
            ("value", value_scale, self.value_scale),
            ("coordinate", coordinate_scale, self.coordinate_scale),
        ):
            if factor is None:
                continue
            if formula is None:
                raise DataError(f"{axis}_scale = {factor!r}: the {axis} is already in SI units")
            if not (math.isfinite(factor) and factor > 0):
                raise DataError(f"{axis}_scale = {factor!r}: must be finite and > 0")
            if axis == "value":
                units = OBSERVABLES[self.observable].units
                changes.update(value=self.value * factor, sigma=self.sigma * factor, units=units)
                changes.update(value_scale=None)
            else:
                units = COORDINATE_UNITS[self.coordinate_name]
                changes.update(coordinate=self.coordinate * factor, coordinate_units=units)
                changes.update(coordinate_scale=None)
        return dataclasses.replace(self, **changes)

    def dimensional(self, **symbols: float):
        """This series in SI units, its scale formulas evaluated for ``symbols``.

        E.g. the Koshizuka & Oka front (Z = z/L against T = t sqrt(2g/L)) for a column
        L = 0.062 m wide: ``series.dimensional(L=0.062, g=9.81)`` gives metres against seconds.
        """
        return self.scaled(
            None if self.value_scale is None else scale_factor(self.value_scale, **symbols),
            None
            if self.coordinate_scale is None
            else scale_factor(self.coordinate_scale, **symbols),
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class MeasuredData:
    """The measurements of one experiment: what one ``calibration/data/*.h5`` file holds.

    Attributes:
      title: one line naming the experiment.
      source: citation, or lab and instrument (synthetic data: how it was made).
      series: series id (free text without "/", e.g. "water_front", "deposit_height_t0.60")
        -> :class:`Series`; at least one.
      synthetic: True for measurements made by a simulation at known parameters.
      truth: synthetic data only: the parameters it was made with, dotted names -> values
        ({"water.eta_w": 2000.0}), in the units of jdem.Params.
      notes: free text (uncertainty, how sigma was chosen, conditions).
      scene: optional: the scene name or text the data was made with (or is meant for).
    """

    title: str
    source: str
    series: dict
    synthetic: bool = False
    truth: dict | None = None
    notes: str = ""
    scene: str | None = None

    def __post_init__(self):
        _text("title", self.title, required=True)
        _text("source", self.source, required=True)
        _text("notes", self.notes)
        if self.scene is not None:
            _text("scene", self.scene)
        if not isinstance(self.synthetic, bool | np.bool_):
            raise _FieldError("synthetic", self.synthetic, "expected true or false")
        object.__setattr__(self, "synthetic", bool(self.synthetic))
        if self.synthetic != (self.truth is not None):
            why = (
                "synthetic data needs its truth (the parameters it was made with)"
                if self.synthetic
                else "only synthetic data has a truth; set synthetic = True or drop it"
            )
            raise _FieldError("truth", self.truth, why)
        if self.truth is not None:
            if not isinstance(self.truth, dict):
                raise _FieldError("truth", self.truth, "expected {dotted name: value}")
            for key, v in self.truth.items():
                if not isinstance(key, str) or not key:
                    raise _FieldError("truth", key, "keys are dotted parameter names")
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise _FieldError(f"truth[{key!r}]", v, "expected a finite number")
            object.__setattr__(self, "truth", {k: float(v) for k, v in self.truth.items()})
        if not isinstance(self.series, dict) or not self.series:
            raise _FieldError("series", self.series, "expected {id: Series} with at least one")
        for key, s in self.series.items():
            if not isinstance(key, str) or not key.strip() or "/" in key or key in (".", ".."):
                raise _FieldError("series id", key, "a non-empty name without '/'")
            if not isinstance(s, Series):
                raise _FieldError(f"series[{key!r}]", s, "expected a jdem.measured.Series")
        object.__setattr__(self, "series", dict(self.series))


# --- HDF5 ----------------------------------------------------------------------------------

_SERIES_ATTRS = (
    "observable",
    "coordinate_name",
    "time",
    "source",
    "value_scale",
    "coordinate_scale",
)


def _series_place(key: str, field: str, index=None) -> str:
    """Where a Series field lives in the file."""
    group = f"series/{key}"
    at = "" if index is None else f"[{index}]"
    if field in ("coordinate", "value", "sigma"):
        return f"{group}/{field}{at}"
    if field in ("units", "coordinate_units"):
        return f"{group}/{'value' if field == 'units' else 'coordinate'}.attrs['units']"
    return f"{group}.attrs[{field!r}]"


def _attr(obj, name, path, place, required=True, default=None):
    if name not in obj.attrs:
        if required:
            raise DataError(f"{path}: {place}.attrs[{name!r}] is missing")
        return default
    v = obj.attrs[name]
    if isinstance(v, bytes):
        v = v.decode()
    elif isinstance(v, np.generic):
        v = v.item()
    return v


def _read_series(f, key, path):
    place = f"series/{key}"
    g = f["series"][key]
    if not isinstance(g, h5py.Group):
        raise DataError(f"{path}: {place} is a dataset; each series is a group")
    fields = {}
    for name in _SERIES_ATTRS:
        required = name in ("observable", "coordinate_name")
        fields[name] = _attr(g, name, path, place, required=required, default=None)
    fields["source"] = fields["source"] or ""
    units = {}
    for name in ("coordinate", "value", "sigma"):
        if name not in g or not isinstance(g[name], h5py.Dataset):
            raise DataError(f"{path}: {place}/{name} is missing (a dataset of {name}s)")
        ds = g[name]
        if ds.dtype.kind not in "fiu":
            raise DataError(f"{path}: {place}/{name} has dtype {ds.dtype}: expected numbers")
        fields[name] = ds[()]
        units[name] = _attr(ds, "units", path, f"{place}/{name}")
    fields.update(units=units["value"], coordinate_units=units["coordinate"])
    try:
        series = Series(**fields)
    except _FieldError as err:
        where = _series_place(key, err.field, err.index)
        raise DataError(f"{path}: {where} = {err.value!r}: {err.why}") from None
    if units["sigma"] != series.units:
        raise DataError(
            f"{path}: {place}/sigma.attrs['units'] = {units['sigma']!r}: sigma is in the value's "
            f"units, {series.units!r}"
        )
    return series


def read_measured(path) -> MeasuredData:
    """Read and check a measured-data file; DataError naming the place of anything wrong."""
    path = str(path)
    if not os.path.exists(path):
        raise DataError(f"{path}: no such file")
    try:
        with h5py.File(path, "r") as f:
            return _read_file(f, path)
    except OSError as err:
        raise DataError(
            f"{path}: not a readable HDF5 file ({err}); truncated or not HDF5? Rebuild it with "
            "`jdem data import` or jdem.measured.write_measured"
        ) from None


def _read_file(f, path) -> MeasuredData:
    fmt = _attr(f, "format", path, "", required=False)
    if fmt != FORMAT:
        what = "a jdem run file (frames/)" if "frames" in f else "not a jdem measured-data file"
        raise DataError(f"{path}: .attrs['format'] = {fmt!r}: {what}; expected {FORMAT!r}")
    version = _attr(f, "format_version", path, "")
    if version != FORMAT_VERSION:
        raise DataError(
            f"{path}: .attrs['format_version'] = {version!r}: this jdem reads version "
            f"{FORMAT_VERSION}" + ("; upgrade jdem" if isinstance(version, int) else "")
        )
    fields = {name: _attr(f, name, path, "") for name in ("title", "source", "synthetic")}
    fields["notes"] = _attr(f, "notes", path, "", required=False, default="")
    fields["scene"] = _attr(f, "scene", path, "", required=False)
    truth = _attr(f, "truth", path, "", required=False)
    if truth is not None:
        try:
            truth = json.loads(truth)
        except (TypeError, json.JSONDecodeError) as err:
            raise DataError(f"{path}: .attrs['truth'] = {truth!r}: not JSON ({err})") from None
    fields["truth"] = truth
    if "series" not in f or not isinstance(f["series"], h5py.Group):
        raise DataError(f"{path}: group series/ is missing (one group per measured series)")
    fields["series"] = {key: _read_series(f, key, path) for key in f["series"]}
    try:
        return MeasuredData(**fields)
    except _FieldError as err:
        root = err.field.partition("[")[0]
        where = "series/" if root == "series" else f".attrs[{root!r}]" + err.field[len(root) :]
        raise DataError(f"{path}: {where} = {err.value!r}: {err.why}") from None


def write_measured(path, data: MeasuredData) -> None:
    """Write ``data`` to ``path`` (replacing it; written to a temporary file, then renamed)."""
    if not isinstance(data, MeasuredData):
        raise DataError(f"{path}: expected a MeasuredData, got {type(data).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            _write_file(f, data)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def _write_file(f, data: MeasuredData):
    from jdem import __version__

    f.attrs.update(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        title=data.title,
        source=data.source,
        synthetic=data.synthetic,
        notes=data.notes,
        jdem_version=__version__,
    )
    if data.truth is not None:
        f.attrs["truth"] = json.dumps(data.truth, sort_keys=True)
    if data.scene is not None:
        f.attrs["scene"] = data.scene
    group = f.create_group("series", track_order=True)  # ids in the order given
    for key, s in data.series.items():
        g = group.create_group(key)
        for name in _SERIES_ATTRS:
            value = getattr(s, name)
            if value is not None and value != "":
                g.attrs[name] = value
        units = {"coordinate": s.coordinate_units, "value": s.units, "sigma": s.units}
        for name, u in units.items():
            g.create_dataset(name, data=getattr(s, name)).attrs["units"] = u


# --- CSV -----------------------------------------------------------------------------------


def _si(option, units, si, scale):
    """(stored units, factor) for CSV ``units``; a dimensionless column needs a scale."""
    if units not in UNITS:
        raise DataError(f"{option} = {units!r}: unknown units; known: {', '.join(UNITS)}")
    stored, factor = UNITS[units]
    if stored != si and not (stored == "1" and scale is not None):
        raise DataError(
            f"{option} = {units!r}: this column is in {si!r}"
            + (" (or '1' with a scale formula)" if si != "1" else "")
        )
    return stored, factor


def _read_csv(csv_path, delimiter):
    """(header, [(line number, cells)]): '#' lines and blank lines skipped."""
    try:
        text = Path(csv_path).read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise DataError(f"{csv_path}: cannot read ({err})") from None
    lines = [
        (n, line)
        for n, line in enumerate(text.splitlines(), 1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise DataError(f"{csv_path}: no header line (only comments or blank lines)")
    if delimiter is None:
        header = lines[0][1]
        delimiter = next((d for d in ",\t;" if d in header), None)
    if delimiter is None:
        rows = [(n, line.split()) for n, line in lines]
    else:
        rows = [(n, next(csv.reader([line], delimiter=delimiter))) for n, line in lines]
    header = [c.strip() for c in rows[0][1]]
    repeated = sorted({c for c in header if header.count(c) > 1})
    if repeated:
        raise DataError(f"{csv_path}: line {rows[0][0]}: column names {repeated} repeat")
    return header, [(n, [c.strip() for c in cells]) for n, cells in rows[1:]]


def import_csv(
    csv_path,
    *,
    observable: str,
    coordinate_column: str,
    value_column: str,
    units: str,
    coordinate_units: str,
    sigma_column: str | None = None,
    sigma: float | None = None,
    time: float | None = None,
    source: str = "",
    value_scale: str | None = None,
    coordinate_scale: str | None = None,
    delimiter: str | None = None,
) -> Series:
    """A Series from the columns of a CSV file, converted to SI units.

    The first line that is neither blank nor a ``#`` comment is the header (column names);
    cells are separated by ``delimiter`` (default: ",", tab or ";" as the header uses, else
    whitespace). ``units`` (of the value and sigma columns) and ``coordinate_units`` are names
    from :data:`UNITS` ("mm", "ms", "L", "%", ...), converted to the stored SI units; "1" keeps
    a dimensionless column, which then needs its scale formula (``value_scale``,
    ``coordinate_scale``). The uncertainty is a column (``sigma_column``) or one ``sigma`` for
    every point, in ``units``. ``time`` [s]: when a deposit profile was measured.
    """
    if (sigma_column is None) == (sigma is None):
        raise DataError(f"{csv_path}: give either a sigma column or a constant sigma (one of them)")
    obs = OBSERVABLES.get(observable)
    if obs is None:
        raise DataError(f"observable = {observable!r}: unknown; known: {', '.join(OBSERVABLES)}")
    value_units, value_factor = _si("units", units, obs.units, value_scale)
    coord_units, coord_factor = _si(
        "coordinate_units",
        coordinate_units,
        COORDINATE_UNITS[obs.coordinate_name],
        coordinate_scale,
    )
    header, rows = _read_csv(csv_path, delimiter)
    if not rows:
        raise DataError(f"{csv_path}: no data rows after the header {header}")
    wanted = [coordinate_column, value_column] + ([sigma_column] if sigma_column else [])
    for name in wanted:
        if name not in header:
            close = difflib.get_close_matches(name, header, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise DataError(f"{csv_path}: no column {name!r}{hint}; the header has {header}")
    columns = {name: [] for name in wanted}
    for n, cells in rows:
        if len(cells) != len(header):
            raise DataError(
                f"{csv_path}: line {n} has {len(cells)} cells; the header has {len(header)}"
            )
        for name in wanted:
            cell = cells[header.index(name)]
            try:
                columns[name].append(float(cell))
            except ValueError:
                why = "empty cell" if not cell else "not a number"
                raise DataError(
                    f"{csv_path}: line {n}, column {name!r} = {cell!r}: {why}"
                ) from None
    s = np.asarray(columns[sigma_column]) if sigma_column else np.full(len(rows), float(sigma))
    column_of = {"coordinate": coordinate_column, "value": value_column, "sigma": sigma_column}
    try:
        return Series(
            observable=observable,
            coordinate=np.asarray(columns[coordinate_column]) * coord_factor,
            value=np.asarray(columns[value_column]) * value_factor,
            sigma=s * value_factor,
            units=value_units,
            coordinate_units=coord_units,
            time=time,
            source=source,
            value_scale=value_scale,
            coordinate_scale=coordinate_scale,
        )
    except _FieldError as err:
        if err.index is not None and column_of.get(err.field):
            line, cell = rows[err.index][0], rows[err.index][1][header.index(column_of[err.field])]
            where = f"line {line}, column {column_of[err.field]!r} = {cell!r}"
        elif err.field == "sigma":
            where = f"sigma = {sigma!r}"
        else:
            option = err.field.replace("_", "-")
            where = f"{err.field} (--{option}) = {err.value!r}"
        raise DataError(f"{csv_path}: {where}: {err.why}") from None


# --- summary -------------------------------------------------------------------------------


def _range(a) -> str:
    return f"{a.min():.4g}" if a.min() == a.max() else f"{a.min():.4g} .. {a.max():.4g}"


def summary(data: MeasuredData, values: bool = False) -> str:
    """A readable description of ``data`` (what ``jdem data show`` prints)."""

    def item(label, text):
        return textwrap.fill(text, 100, initial_indent=f"{label:<11}", subsequent_indent=" " * 11)

    lines = [
        item("title:", data.title),
        item("source:", data.source),
        item("synthetic:", "yes" if data.synthetic else "no (measured)"),
    ]
    if data.truth is not None:
        lines.append(
            item("truth:", ", ".join(f"{k} = {v:g}" for k, v in sorted(data.truth.items())))
        )
    if data.scene is not None:
        first = (data.scene.strip().splitlines() or [""])[0]
        lines.append(item("scene:", first + (" ..." if "\n" in data.scene.strip() else "")))
    if data.notes:
        lines.append(item("notes:", data.notes))
    lines.append(f"series ({len(data.series)}):")
    for key, s in data.series.items():
        at = f" at t = {s.time:g} s" if s.time is not None else ""
        lines.append(f"  {key}: {s.observable} against {s.coordinate_name}{at}, {len(s)} points")
        si_units = OBSERVABLES[s.observable].units
        for label, arr, units, scale, si in (
            (
                s.coordinate_name,
                s.coordinate,
                s.coordinate_units,
                s.coordinate_scale,
                COORDINATE_UNITS[s.coordinate_name],
            ),
            ("value", s.value, s.units, s.value_scale, si_units),
            ("sigma", s.sigma, s.units, s.value_scale, si_units),
        ):
            scaled = f"; in {si}: × {scale}" if scale is not None else ""
            lines.append(f"    {label:<6} {_range(arr)} [{units}]{scaled}")
        if s.source and s.source != data.source:
            lines.append(
                textwrap.fill(
                    s.source, 100, initial_indent="    source: ", subsequent_indent=" " * 12
                )
            )
        if values:
            lines.append(f"    {s.coordinate_name:>12} {'value':>12} {'sigma':>12}")
            lines += [
                f"    {c:12.6g} {v:12.6g} {e:12.6g}"
                for c, v, e in zip(s.coordinate, s.value, s.sigma, strict=True)
            ]
    return "\n".join(lines)
