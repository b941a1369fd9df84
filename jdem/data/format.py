"""The measured-data format: what one ``calibration/data/*.h5`` file holds, checked field by field.

One file holds the measurements of one experiment (docs/DATA.md)::

  /                  attrs: format = "jdem-measured-data", format_version = 1, title, source,
                            synthetic (bool), truth (JSON; synthetic data only), scene (optional),
                            notes, jdem_version
  series/<id>/       attrs: observable, coordinate_name ("time" or "x"), time [s] (deposit
                            profiles only), at (located observables only: a gauge or section
                            x [m], or a size class [d_min, d_max) [m]), source (optional),
                            value_scale, coordinate_scale (optional: dimensionless series)
      coordinate     (n,)  s or m (or 1)   strictly increasing
      value          (n,)  the observable's units (or 1)
      sigma          (n,)  as value; finite, > 0: one standard deviation of each value

Every dataset has a ``units`` attribute. Values are stored in the observable's SI units
(:data:`OBSERVABLES`), or dimensionless ("1") with a scale formula on the group such as
``value_scale = "L"`` and ``coordinate_scale = "sqrt(L/(2*g))"``: the factor [SI units per stored
unit] that turns the stored numbers into the observable's units, evaluated for the symbols the fit
chooses (:meth:`Series.dimensional`). Every error is a :class:`DataError` naming the file, the
place in it (``series/front/sigma[3]``, ``series/front.attrs['observable']``), the value and what
to do. The HDF5 reader and writer are :mod:`jdem.data.hdf5`.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import NamedTuple

import numpy as np

from jdem.data.errors import DataError, FieldError
from jdem.data.scales import parse_scale, scale_factor

FORMAT = "jdem-measured-data"
FORMAT_VERSION = 1


class Observable(NamedTuple):
    """What a series measures, and the :func:`jdem.observe.make_profiles_fn` profile it matches."""

    units: str
    """stored (SI) units of the value and sigma"""
    coordinate_name: str
    """"time" or "x" """
    profile: str
    """the key of make_profiles_fn's output (and of the run file's profiles/)"""
    component: int | None
    """the component of that profile (0: x of the (3,) dam force), or None"""
    doc: str
    parameter: str | None = None
    """the place a located profile is measured at (:data:`jdem.observe.LOCATED`), or None"""


OBSERVABLES = {
    "captured_fraction": Observable(
        "1", "time", "captured_fraction", None, "gravel volume fraction upstream of the dam line"
    ),
    "outflow_volume": Observable(
        "m^3", "time", "outflow_volume", None, "water volume downstream of the dam line"
    ),
    "pillar_force_x": Observable(
        "N",
        "time",
        "pillar_force",
        0,
        "x component of the total force on the dam, at the run's output interval or coarser",
    ),
    "end_wall_force_x": Observable(
        "N",
        "time",
        "end_wall_force",
        0,
        "x component of the force on the flume's downstream end wall (a load cell behind it, "
        "or its pressure transducers integrated), at the run's output interval or coarser",
    ),
    "water_front": Observable("m", "time", "water_front", None, "downstream-most water position"),
    "deposit_height": Observable(
        "m",
        "x",
        "deposit_height",
        None,
        "gravel surface height along x at one time (the deposit profile: upstream of the dam, "
        "give positions x < dam_x)",
    ),
    "water_depth": Observable(
        "m",
        "time",
        "water_depth",
        None,
        "water surface height above the bed at a gauge",
        "x [m] of the gauge",
    ),
    "surface_velocity": Observable(
        "m/s",
        "time",
        "surface_velocity",
        None,
        "mean x-velocity of the water particles in the top layer at a section (as PIV gives)",
        "x [m] of the section",
    ),
    "captured_volume": Observable(
        "m^3",
        "time",
        "captured_volume",
        None,
        "gravel volume upstream of the dam line in one size class",
        "[d_min, d_max) [m] of the class",
    ),
    "gravel_front": Observable(
        "m",
        "time",
        "gravel_front",
        None,
        "downstream-most gravel position (a deposit's or a collapsed column's front)",
    ),
    "gravel_top": Observable(
        "m", "time", "gravel_top", None, "height of the highest gravel top (a column's height)"
    ),
    "captured_logs": Observable(
        "1",
        "time",
        "captured_logs",
        None,
        "number of logs with their centre upstream of the dam line",
    ),
    "captured_log_fraction": Observable(
        "1",
        "time",
        "captured_log_fraction",
        None,
        "log volume fraction upstream of the dam line (a log counts where its centre is)",
    ),
    "log_alignment": Observable(
        "1",
        "time",
        "log_alignment",
        None,
        "mean |cos| of the angle between the flow and the axes of the logs at the dam "
        "(within one log length upstream of the dam line): 1 end-on, 0 across",
    ),
}
"""The observables a series may hold: stored units, coordinate, the profile, its place."""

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


def _text(field, value, required=False):
    if not isinstance(value, str):
        raise FieldError(field, value, "expected a string")
    if required and not value.strip():
        raise FieldError(field, value, "must not be empty")
    return value


def _finite(number) -> bool:
    """True for a number a float holds and that is finite (an int past 1e308 is not)."""
    try:
        return math.isfinite(number)
    except OverflowError:
        return False


def _array(field, value, length=None):
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise FieldError(field, value, f"expected numbers ({err})") from None
    if a.ndim == 0 and length is not None:
        a = np.full(length, float(a))
    if a.ndim != 1 or len(a) == 0:
        raise FieldError(field, f"shape {a.shape}", "expected a 1-D array of at least one value")
    if length is not None and len(a) != length:
        raise FieldError(field, f"length {len(a)}", f"coordinate has length {length}; must match")
    bad = np.flatnonzero(~np.isfinite(a))
    if len(bad):
        raise FieldError(field, a[bad[0]], "must be finite", bad[0])
    a.setflags(write=False)
    return a


def _stored_units(field, units, si, scale, scale_field):
    """Check ``units`` against the SI units ``si`` (or "1" with a scale formula)."""
    _text(field, units)
    if scale is not None:
        try:
            parse_scale(_text(scale_field, scale, required=True))
        except ValueError as err:
            raise FieldError(scale_field, scale, str(err)) from None
        if units != "1":
            raise FieldError(field, units, f"a series with {scale_field} is stored as '1'")
    elif units != si:
        convert = ", ".join(k for k, (v, _) in UNITS.items() if v == si and k != si)
        raise FieldError(
            field,
            units,
            f"stored in {si!r} (or '1' with a {scale_field} formula); convert the numbers"
            + (f" (import_csv / `jdem data import` convert {convert})" if convert else ""),
        )


def _increasing(coordinate):
    step = np.flatnonzero(np.diff(coordinate) <= 0)
    if len(step):
        i = step[0] + 1
        raise FieldError(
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
            raise FieldError(
                "time", time, "only a profile along x has a time; a time series has none"
            )
        return None
    if isinstance(time, bool) or not isinstance(time, int | float | np.number):
        raise FieldError(
            "time", time, "a deposit profile needs the time it was measured [s], a number"
        )
    if not (_finite(time) and time >= 0):
        raise FieldError("time", time, "must be finite and >= 0 [s]")
    return float(time)


def place_of(observable: str, at):
    """The place of a located series of ``observable`` (a float x [m], or a (d_min, d_max)
    class [m]), checked; None for an observable that is not located
    (:attr:`Observable.parameter`). FieldError("at", ...) for a missing, refused or bad one."""
    obs = OBSERVABLES[observable]
    if obs.parameter is None:
        if at is not None:
            raise FieldError(
                "at",
                at,
                f"{observable} is not measured at a place; only "
                + ", ".join(k for k, o in OBSERVABLES.items() if o.parameter)
                + " have one",
            )
        return None
    if at is None:
        raise FieldError("at", at, f"{observable} needs its place: the {obs.parameter}")
    pair = obs.profile == "captured_volume"  # a size class; the others are one x
    try:
        a = np.array(at, dtype=np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != ((2,) if pair else ()) or isinstance(at, bool):
        raise FieldError(
            "at", at, f"expected the {obs.parameter}: {'two numbers' if pair else 'one number'}"
        )
    if not np.all(np.isfinite(a)):
        raise FieldError("at", at, "must be finite")
    if pair:
        if not 0 <= a[0] < a[1]:
            raise FieldError("at", at, "a size class needs 0 <= d_min < d_max [m]")
        return (float(a[0]), float(a[1]))
    return float(a)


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
      at: where a located observable (its :attr:`Observable.parameter`) was measured: the gauge
        or section x [m] (a float), or the size class (d_min, d_max) [m] of captured_volume;
        required for those observables, None for every other.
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
    at: float | tuple | None = None
    source: str = ""
    value_scale: str | None = None
    coordinate_scale: str | None = None

    def __post_init__(self):
        obs = OBSERVABLES.get(self.observable) if isinstance(self.observable, str) else None
        if obs is None:
            close = difflib.get_close_matches(str(self.observable), list(OBSERVABLES), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise FieldError(
                "observable", self.observable, f"unknown{hint}; known: {', '.join(OBSERVABLES)}"
            )
        name = obs.coordinate_name if self.coordinate_name is None else self.coordinate_name
        if name != obs.coordinate_name:
            raise FieldError(
                "coordinate_name",
                name,
                f"{self.observable} is measured against {obs.coordinate_name!r}",
            )
        coordinate = _increasing(_array("coordinate", self.coordinate))
        value = _array("value", self.value, len(coordinate))
        sigma = _array("sigma", self.sigma, len(coordinate))
        if np.any(sigma <= 0):
            i = np.flatnonzero(sigma <= 0)[0]
            raise FieldError("sigma", sigma[i], "must be > 0 (one standard deviation)", i)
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
        checked["at"] = place_of(self.observable, self.at)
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
            raise FieldError("synthetic", self.synthetic, "expected true or false")
        object.__setattr__(self, "synthetic", bool(self.synthetic))
        if self.synthetic != (self.truth is not None):
            why = (
                "synthetic data needs its truth (the parameters it was made with)"
                if self.synthetic
                else "only synthetic data has a truth; set synthetic = True or drop it"
            )
            raise FieldError("truth", self.truth, why)
        if self.truth is not None:
            if not isinstance(self.truth, dict):
                raise FieldError("truth", self.truth, "expected {dotted name: value}")
            for key, v in self.truth.items():
                if not isinstance(key, str) or not key:
                    raise FieldError("truth", key, "keys are dotted parameter names")
                if isinstance(v, bool) or not isinstance(v, int | float) or not _finite(v):
                    raise FieldError(f"truth[{key!r}]", v, "expected a finite number")
            object.__setattr__(self, "truth", {k: float(v) for k, v in self.truth.items()})
        if not isinstance(self.series, dict) or not self.series:
            raise FieldError("series", self.series, "expected {id: Series} with at least one")
        for key, s in self.series.items():
            if not isinstance(key, str) or not key.strip() or "/" in key or key in (".", ".."):
                raise FieldError("series id", key, "a non-empty name without '/'")
            if not isinstance(s, Series):
                raise FieldError(f"series[{key!r}]", s, "expected a jdem.data.Series")
        object.__setattr__(self, "series", dict(self.series))
