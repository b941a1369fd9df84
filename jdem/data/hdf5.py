"""The measured-data HDF5 file: :func:`read_measured`, :func:`write_measured` and the lock that an
update (read, modify, write) holds.

The reader follows nothing out of the file: every member it reads must be a group or dataset
stored in the file itself; a soft or external link (dangling or not), a dataset whose data lie in
external files and a virtual dataset are refused by name.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

import h5py
import numpy as np

from jdem import outputs
from jdem.data.errors import DataError, FieldError, shown
from jdem.data.format import FORMAT, FORMAT_VERSION, MeasuredData, Series

LOCK_WAIT = 5.0
"""How long an update waits for another process writing the same file [s]."""
LOCK_POLL = 0.05
"""How often a waiting update tries the lock again [s]."""

_SERIES_ATTRS = (
    "observable",
    "coordinate_name",
    "time",
    "at",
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
    if isinstance(v, np.ndarray | h5py.Empty):
        raise DataError(f"{path}: {place}.attrs[{name!r}] = {v!r}: expected one value")
    if isinstance(v, bytes):
        try:
            v = v.decode()
        except UnicodeDecodeError as err:
            raise DataError(f"{path}: {place}.attrs[{name!r}] = {v!r}: not UTF-8 ({err})") from None
    elif isinstance(v, np.generic):
        v = v.item()
    return v


def _place_attr(g, path, place):
    """The ``at`` attribute of a series group: one number, or two (a size class); None if
    absent. Its meaning is checked by :class:`Series`."""
    if "at" not in g.attrs:
        return None
    v = g.attrs["at"]
    if isinstance(v, np.ndarray) and v.dtype.kind in "fiu" and v.shape == (2,):
        return tuple(float(x) for x in v)
    return _attr(g, "at", path, place)


def _member(group, name, path, place):
    """``group[name]`` if it is stored in this file, None if absent; DataError for a link."""
    link = group.get(name, getlink=True)
    if link is None:
        return None
    if isinstance(link, h5py.ExternalLink):
        raise DataError(
            f"{path}: {place} is an external link to {link.filename}:{link.path}; the reader "
            "follows no link out of the file: store the data in this file"
        )
    if isinstance(link, h5py.SoftLink):  # dangling, circular or not: never resolved
        raise DataError(
            f"{path}: {place} is a soft link to {link.path}; the reader follows no link: store "
            "the group or dataset itself"
        )
    obj = group[name]
    if isinstance(obj, h5py.Dataset) and (obj.external or obj.is_virtual):
        where = "in external files" if obj.external else "in other datasets (virtual)"
        raise DataError(f"{path}: {place} keeps its data {where}; store them in this file")
    return obj


def _read_series(f, key, path):
    place = f"series/{key}"
    g = _member(f["series"], key, path, place)
    if not isinstance(g, h5py.Group):
        raise DataError(f"{path}: {place} is a dataset; each series is a group")
    fields = {}
    for name in _SERIES_ATTRS:
        required = name in ("observable", "coordinate_name")
        fields[name] = (
            _place_attr(g, path, place)
            if name == "at"
            else _attr(g, name, path, place, required=required, default=None)
        )
    fields["source"] = fields["source"] or ""
    units = {}
    for name in ("coordinate", "value", "sigma"):
        ds = _member(g, name, path, f"{place}/{name}")
        if not isinstance(ds, h5py.Dataset):
            raise DataError(f"{path}: {place}/{name} is missing (a dataset of {name}s)")
        if ds.dtype.kind not in "fiu":
            raise DataError(f"{path}: {place}/{name} has dtype {ds.dtype}: expected numbers")
        fields[name] = ds[()]
        units[name] = _attr(ds, "units", path, f"{place}/{name}")
    fields.update(units=units["value"], coordinate_units=units["coordinate"])
    try:
        series = Series(**fields)
    except FieldError as err:
        where = _series_place(key, err.field, err.index)
        raise DataError(f"{path}: {where} = {shown(err.value)}: {err.why}") from None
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
            "`jdem data import` or jdem.data.write_measured"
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
        except (TypeError, json.JSONDecodeError, RecursionError) as err:
            raise DataError(f"{path}: .attrs['truth'] = {truth!r}: not JSON ({err})") from None
    fields["truth"] = truth
    if not isinstance(_member(f, "series", path, "series"), h5py.Group):
        raise DataError(f"{path}: group series/ is missing (one group per measured series)")
    fields["series"] = {key: _read_series(f, key, path) for key in f["series"]}
    try:
        return MeasuredData(**fields)
    except FieldError as err:
        root = err.field.partition("[")[0]
        where = "series/" if root == "series" else f".attrs[{root!r}]" + err.field[len(root) :]
        raise DataError(f"{path}: {where} = {shown(err.value)}: {err.why}") from None


@contextlib.contextmanager
def updating(path, timeout: float = LOCK_WAIT):
    """Hold the output lock of ``path`` (:func:`jdem.outputs.lock`) for a whole read-modify-write
    of it; the block gets ``path`` as a Path.

    Another writer of the same file is waited for up to ``timeout`` [s] (another update takes
    well under a second); then the lock's OutputError, which says that it waited.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + timeout
    with contextlib.ExitStack() as held:
        while True:
            try:
                held.enter_context(outputs.lock(path))
                break
            except outputs.OutputError as err:
                if time.monotonic() >= deadline:
                    raise outputs.OutputError(f"{err} (waited {timeout:g} s)") from None
                time.sleep(LOCK_POLL)
        yield path


def write_measured(path, data: MeasuredData) -> None:
    """Write ``data`` to ``path``, replacing it, under its lock: written to a temporary file
    beside it, then renamed into place (:func:`jdem.outputs.replace_atomically`), so a failed
    write leaves the old file (or none)."""
    if not isinstance(data, MeasuredData):
        raise DataError(f"{path}: expected a MeasuredData, got {type(data).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp):
        with h5py.File(tmp, "w") as f:
            _write_file(f, data)

    outputs.replace_atomically(path, write)


def _write_file(f, data: MeasuredData):
    from jdem._version import __version__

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
                g.attrs[name] = np.asarray(value, float) if name == "at" else value
        units = {"coordinate": s.coordinate_units, "value": s.units, "sigma": s.units}
        for name, u in units.items():
            g.create_dataset(name, data=getattr(s, name)).attrs["units"] = u
