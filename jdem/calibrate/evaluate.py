"""A fit's loss at given coefficient sets: ``jdem calibrate FIT.toml --evaluate POINTS.csv``.

The points file is CSV: a header naming each fitted coefficient once (the dotted names of the
fit's ``[parameters]``, in any order), then one row of values per point; blank lines and lines
starting with ``#`` are skipped. Every point is evaluated on the fit's own packings, dt and
residual weights and profiles (:func:`jdem.calibrate.fit.build_problem`, for ``estimator =
"auto"`` the trust check's choice of profiles, :func:`jdem.calibrate.fit.resolve_method`, and
:func:`jdem.calibrate.uncertainty.weigh_by_packing_spread` at the fit's start, as ``jdem
calibrate`` does before its first iteration), so the loss is the one the fit minimises:
L = 0.5 |r|^2 of the stacked weighted residuals r. Given the fit's file (``--fit-file``), the
points run on the contact-list widths that fit used (:func:`jdem.calibrate.fit.weigh_as_the_fit`):
under chaos a float32 loss depends on them, and only then does a point of the fit's history
give the loss the fit logged there.

With ``--fresh M`` the points run on M packings the fit never ran, those its ensemble
uncertainty uses (K to K + M - 1, K the fit's ``members``), with the residual weights of the
fit's own packings: the loss of the M packings' mean there compares points on data the fit did
not choose them on (under chaos a fit's own packings favour the point it found).

The table written (``.csv`` or ``.h5``, by the suffix of ``-o``) holds per point its values,
``loss`` (inf where the run failed), ``failed`` (the reason, or empty), the residuals r (R,) and
each series' prediction (the mean over the packings, in the series' units). In CSV the
residuals are the columns ``residual:EXPERIMENT/SERIES:i`` and the predictions
``predicted:EXPERIMENT/SERIES:i``; the HDF5 file (format ``jdem-evaluation``) also holds each
series' coordinate, measured values and the sigma its residuals were divided by.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from jdem.calibrate.spec import FitError

FORMAT = "jdem-evaluation"
SUFFIXES = (".csv", ".h5")
CHUNK = 16
"""Points per batched evaluation (each runs every packing of every experiment)."""


def read_points(path, space) -> np.ndarray:
    """The coefficient values (B, P) of the points file ``path``, in the order of ``space``.

    FitError, naming the line, column and value, for an unknown or missing column, a row with
    another number of cells, a value that is not a finite number, or one outside its box."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise FitError(f"--evaluate {path}: cannot read ({err})") from None
    lines = [
        (n, line)
        for n, line in enumerate(text.splitlines(), 1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise FitError(f"--evaluate {path}: no header; give the columns {', '.join(space.names)}")
    rows = list(csv.reader([line for _, line in lines]))
    header = [c.strip() for c in rows[0]]
    where = f"--evaluate {path}, line {lines[0][0]}"
    for column in header:
        if column not in space.names:
            raise FitError(
                f"{where}: column {column!r} is not a fitted coefficient "
                f"(the fit's: {', '.join(space.names)})"
            )
        if header.count(column) > 1:
            raise FitError(f"{where}: column {column!r} given twice")
    missing = [n for n in space.names if n not in header]
    if missing:
        raise FitError(f"{where}: no column for {', '.join(missing)}")
    if len(rows) == 1:
        raise FitError(f"--evaluate {path}: no point below the header")
    order = [header.index(n) for n in space.names]
    points = []
    for (n, _), cells in zip(lines[1:], rows[1:], strict=True):
        if len(cells) != len(header):
            raise FitError(
                f"--evaluate {path}, line {n}: {len(cells)} values, the header has "
                f"{len(header)} columns ({', '.join(header)})"
            )
        points.append([_value(path, n, header[i], cells[i], space) for i in order])
    return np.asarray(points, float)


def _value(path, line, column, cell, space) -> float:
    """One cell as a value inside its coefficient's box (FitError naming it otherwise)."""
    where = f"--evaluate {path}, line {line}: {column} = {cell.strip()!r}"
    try:
        value = float(cell)
    except ValueError:
        raise FitError(f"{where}: not a number") from None
    c = space.coefficients[space.names.index(column)]
    if not math.isfinite(value) or not c.lower < value < c.upper:
        raise FitError(f"{where}: outside the box ({c.lower!r}, {c.upper!r}) of the fit")
    return value


def evaluate(spec, values, log=print, stop=None, fit_attrs=None, fresh: int = 0) -> dict:
    """Evaluate the fit ``spec`` at coefficient ``values`` (B, P) on its own packings, dt and
    weights (``fresh`` > 0: on that many packings after the fit's own, with its weights).
    Returns {values, theta, loss, failed, residuals, series, dt, packings}: ``series`` maps
    ``EXPERIMENT/SERIES`` to its coordinate, measured, sigma, slice (into the residuals) and
    predicted (B, n); ``packings`` the first packing and their number. ``stop`` (an
    interrupts.Deferral) is checked between chunks of points. ``fit_attrs``: the root
    attributes of the fit's file, whose list widths (of its own packings) are used."""
    from jdem.calibrate import uncertainty
    from jdem.calibrate.fit import (
        UNCERTAINTY_CHUNK,
        build_problem,
        profile_width,
        resolve_method,
        stored_width,
        weigh_as_the_fit,
    )
    from jdem.calibrate.problem import loss_of

    space = spec.space
    problem, details = build_problem(spec, log)
    if fit_attrs:  # the profiles that fit ran on
        problem.set_width(stored_width(spec.method, fit_attrs))
    elif spec.method["estimator"] == "auto" and profile_width(spec.method) != profile_width(
        {**spec.method, "estimator": "smoothed"}
    ):  # the profiles depend on the estimator the trust check chooses
        resolve_method(problem, space.theta0, spec, log)
    thetas = np.stack([space.theta(v) for v in values])
    weigh_as_the_fit(problem, space.theta0, fit_attrs or {})  # the fit's own weights
    k = spec.method["members"]
    runs = [(problem, 0)]  # (problem, its first packing) for each batch of packings
    if fresh:
        runs = []
        for first in range(k, k + fresh, UNCERTAINTY_CHUNK):
            other, _ = build_problem(spec, log, min(UNCERTAINTY_CHUNK, k + fresh - first), first)
            for mine, theirs in zip(other.experiments, problem.experiments, strict=True):
                mine.set_width(theirs.width)  # the fit's profiles
            uncertainty.copy_weights(other, problem)
            runs.append((other, first))
    members, failed = [[] for _ in problem.experiments], []
    for first in range(0, len(thetas), CHUNK):
        if stop is not None:
            stop.check()
        batch = [other.evaluate(thetas[first : first + CHUNK]) for other, _ in runs]
        for e, per_point in enumerate(members):
            per_point.append(np.concatenate([ev.members[e] for ev in batch], 1))
        reasons = zip(*(ev.failed for ev in batch), strict=True)
        failed += [next((f for f in fs if f), "") for fs in reasons]
        log(f"jdem: {min(first + CHUNK, len(thetas))} of {len(thetas)} points evaluated")
    members = [np.concatenate(m) for m in members]  # per experiment (B, packings, R_e)
    residuals = np.stack(  # the mean over every packing, with the fit's residual weights
        [uncertainty.members_mean(runs[0][0], members, b, slice(None)) for b in range(len(thetas))]
    )
    series, offset = {}, 0
    for e, exp in enumerate(problem.experiments):
        mean = members[e].mean(1)  # (B, R_e)
        for sid, s in exp.series.items():
            cut = exp.target.slices[sid]
            series[f"{exp.name}/{sid}"] = {
                "coordinate": np.asarray(s.coordinate, float),
                "measured": np.asarray(s.value, float),
                "sigma": exp.target.sigma[cut] / math.sqrt(exp.weight),
                "predicted": mean[:, cut],
                "slice": (offset + cut.start, offset + cut.stop),
            }
        offset += exp.size
    return {
        "values": np.asarray(values, float),
        "theta": thetas,
        "loss": loss_of(residuals, failed),
        "failed": failed,
        "residuals": residuals,
        "series": series,
        "dt": details["dt"],
        "packings": (runs[0][1], fresh or k),
    }


def columns(series: dict) -> list[str]:
    """The residual and prediction column names of the CSV table."""
    out = []
    for kind in ("residual", "predicted"):
        for key, s in series.items():
            out += [f"{kind}:{key}:{i}" for i in range(len(s["measured"]))]
    return out


def write(path, spec, result, inputs: dict):
    """Write :func:`evaluate`'s ``result`` to ``path``: CSV or HDF5 by its suffix."""
    if Path(path).suffix == ".csv":
        write_csv(path, spec.space.names, result)
    else:
        write_h5(path, spec, result, inputs)


def write_csv(path, names, result):
    """The CSV table of :func:`evaluate`'s ``result`` (the module doc)."""
    series = result["series"]
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow([*names, "loss", "failed", *columns(series)])
        for i, values in enumerate(result["values"]):
            predicted = [v for s in series.values() for v in s["predicted"][i]]
            cells = [*values, result["loss"][i], result["failed"][i]]
            cells += [*result["residuals"][i], *predicted]
            out.writerow([repr(float(c)) if not isinstance(c, str) else c for c in cells])


def write_h5(path, spec, result, inputs: dict):
    """The HDF5 table of :func:`evaluate`'s ``result``, with the fit's text and inputs."""
    import h5py

    from jdem._version import __version__

    def numbers(group, key, value):
        value = np.asarray(value, float)
        group.create_dataset(key, data=value, fletcher32=value.ndim > 0 and value.size > 0)

    with h5py.File(path, "w") as f:
        f.attrs.update(
            format=FORMAT,
            jdem_version=__version__,
            title=spec.title,
            spec=spec.text,
            names=json.dumps(list(spec.space.names)),
            dt=json.dumps(result["dt"]),
            inputs=json.dumps(inputs),
            packings=json.dumps(result["packings"]),  # [first, number]
        )
        for key in ("values", "theta", "loss", "residuals"):
            numbers(f, key, result[key])
        f.create_dataset("failed", data=result["failed"], dtype=h5py.string_dtype())
        for name, s in result["series"].items():
            g = f.create_group(f"series/{name}")
            for key in ("coordinate", "measured", "sigma", "predicted"):
                numbers(g, key, s[key])
            g.attrs["residual_slice"] = s["slice"]
