"""CSV import: a :class:`~jdem.data.format.Series` from the columns of a CSV file, in SI units,
and one series from the CSV files of repeat runs (their mean and spread).
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import math
from pathlib import Path

import numpy as np

from jdem.data.errors import DataError, FieldError, shown
from jdem.data.format import COORDINATE_UNITS, OBSERVABLES, UNITS, Series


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
    if delimiter is not None and not (isinstance(delimiter, str) and len(delimiter) == 1):
        raise DataError(f"delimiter = {delimiter!r}: expected one character, e.g. ',' or ';'")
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
    at: float | tuple | None = None,
    source: str = "",
    value_scale: str | None = None,
    coordinate_scale: str | None = None,
    until: float | None = None,
    delimiter: str | None = None,
) -> Series:
    """A Series from the columns of a CSV file, converted to SI units.

    The first line that is neither blank nor a ``#`` comment is the header (column names);
    cells are separated by ``delimiter`` (default: ",", tab or ";" as the header uses, else
    whitespace). ``units`` (of the value and sigma columns) and ``coordinate_units`` are names
    from :data:`UNITS` ("mm", "ms", "L", "%", ...), converted to the stored SI units; "1" keeps
    a dimensionless column, which then needs its scale formula (``value_scale``,
    ``coordinate_scale``). The uncertainty is a column (``sigma_column``) or one ``sigma`` for
    every point, in ``units``. ``time`` [s]: when a deposit profile was measured. ``at``: where a
    located observable was measured (a gauge or section x [m], or a size class (d_min, d_max)
    [m]: :attr:`jdem.data.format.Series.at`). ``until``: keep
    only the points of a time series at times <= until [s] (in the stored units when the
    coordinate is dimensionless); every row is checked all the same.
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
    if len(set(wanted)) < len(wanted):
        raise DataError(
            f"{csv_path}: columns {wanted}: coordinate, value and sigma need columns of their own"
        )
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
                    f"{csv_path}: line {n}, column {name!r} = {shown(cell)}: {why}"
                ) from None
    s = np.asarray(columns[sigma_column]) if sigma_column else np.full(len(rows), float(sigma))
    column_of = {"coordinate": coordinate_column, "value": value_column, "sigma": sigma_column}
    try:
        series = Series(
            observable=observable,
            coordinate=np.asarray(columns[coordinate_column]) * coord_factor,
            value=np.asarray(columns[value_column]) * value_factor,
            sigma=s * value_factor,
            units=value_units,
            coordinate_units=coord_units,
            time=time,
            at=at,
            source=source,
            value_scale=value_scale,
            coordinate_scale=coordinate_scale,
        )
    except FieldError as err:
        if err.index is not None and column_of.get(err.field):
            line, cell = rows[err.index][0], rows[err.index][1][header.index(column_of[err.field])]
            where = f"line {line}, column {column_of[err.field]!r} = {shown(cell)}"
        elif err.field == "sigma":
            where = f"sigma = {sigma!r}"
        else:
            option = err.field.replace("_", "-")
            where = f"{err.field} (--{option}) = {shown(err.value)}"
        raise DataError(f"{csv_path}: {where}: {err.why}") from None
    return series if until is None else _window(series, until, csv_path)


def _window(series: Series, until, csv_path) -> Series:
    """The points of a time series at times <= ``until``."""
    if series.coordinate_name != "time":
        raise DataError(
            f"{csv_path}: until (--until) = {until!r}: only a time series has a time window; "
            f"{series.observable} is along {series.coordinate_name}"
        )
    if isinstance(until, bool) or not isinstance(until, int | float) or not math.isfinite(until):
        raise DataError(f"{csv_path}: until (--until) = {until!r}: expected a finite time [s]")
    keep = series.coordinate <= until
    if not keep.any():
        raise DataError(
            f"{csv_path}: until (--until) = {until!r}: no point at or before it; the first is at "
            f"{series.coordinate[0]:g} [{series.coordinate_units}]"
        )
    arrays = {k: getattr(series, k)[keep] for k in ("coordinate", "value", "sigma")}
    return dataclasses.replace(series, **arrays)


def import_runs(csv_paths, *, sigma_column=None, sigma=None, **options) -> Series:
    """One Series from repeat runs of one experiment, one CSV each, sampled at the same times.

    The value is the runs' mean at each coordinate and sigma their sample standard deviation
    (n - 1 degrees of freedom), in quadrature with the runs' own sigma where one is given
    (``sigma_column`` or ``sigma``: the root mean square over the runs); its source says so,
    naming the files. ``options``: those of :func:`import_csv`, the same for every run. One CSV
    is :func:`import_csv` itself, and needs its sigma.
    """
    paths = [str(p) for p in csv_paths]
    if len(paths) == 1:
        return import_csv(paths[0], sigma_column=sigma_column, sigma=sigma, **options)
    if not paths:
        raise DataError("csv_paths = []: give at least one CSV file")
    own = sigma_column is not None or sigma is not None
    # each run is checked as a series of its own; where the spread alone gives sigma, 1 stands
    # in for the run's (and is not used)
    runs = [
        import_csv(p, sigma_column=sigma_column, sigma=sigma if own else 1.0, **options)
        for p in paths
    ]
    first = runs[0]
    for path, run in zip(paths[1:], runs[1:], strict=True):
        _same_coordinates(path, run, paths[0], first)
    values = np.stack([run.value for run in runs])
    variance = values.var(axis=0, ddof=1)
    if own:
        variance = variance + np.mean([run.sigma**2 for run in runs], axis=0)
    zero = np.flatnonzero(variance <= 0)
    if len(zero):
        i = zero[0]
        raise DataError(
            f"{', '.join(paths)}: at {first.coordinate_name} = {first.coordinate[i]:g} "
            f"[{first.coordinate_units}] all {len(runs)} runs give {first.value[i]:g}, so their "
            "spread gives sigma = 0: give the instrument's sigma too (--sigma or --sigma-column, "
            "added in quadrature)"
        )
    made = f"the mean and sample standard deviation of {len(runs)} runs: "
    made += ", ".join(Path(p).name for p in paths)
    source = f"{first.source}; {made}" if first.source else made
    return dataclasses.replace(
        first, value=values.mean(axis=0), sigma=np.sqrt(variance), source=source
    )


def _same_coordinates(path, run: Series, first_path, first: Series) -> None:
    """DataError unless repeat run ``run`` has the coordinates of the first run."""
    n = min(len(run), len(first))
    differ = np.flatnonzero(run.coordinate[:n] != first.coordinate[:n])
    name, units = first.coordinate_name, first.coordinate_units
    if len(differ):
        i = differ[0]
        raise DataError(
            f"{path}: {name}[{i}] = {run.coordinate[i]:g} [{units}], where {first_path} has "
            f"{first.coordinate[i]:g}: repeat runs must share their {name}s (resample them "
            "onto one grid first)"
        )
    if len(run) != len(first):
        raise DataError(
            f"{path}: {len(run)} points, where {first_path} has {len(first)}: repeat runs must "
            f"share their {name}s (cut them to one window with --until, or resample them)"
        )
