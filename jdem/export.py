"""Interchange: a run file as XDMF (ParaView) or as a LAMMPS dump (OVITO).

``xdmf`` writes ``RUN.xdmf``, a temporal collection of particle grids (polyvertex topology,
positions as points; radius, kind and velocity as point attributes) whose data items point into
the run file. Each frame is an HDF5 virtual dataset ``xdmf/position/NNNNNN`` (and
``xdmf/velocity/...``) in the run file: a view of one row of ``frames/position``, no data
copied, which XDMF readers without hyperslab support (meshio) read as well as ParaView does.
A run with logs gets a second temporal collection, ``logs``: one two-node polyline per log from
the centre of one end face to the other (``xdmf/log_ends/NNNNNN``, computed), node attribute
``radius``, cell attributes ``orientation`` (quaternion w, x, y, z) and ``velocity``.

``lammps-dump`` writes ``RUN.dump``, a LAMMPS text dump (``dump custom ... id type radius x y z
vx vy vz``), one block per frame, type 1 gravel and 2 water, in SI units (LAMMPS ``units si``),
box bounds the flume's domain; OVITO and ASE read it. With logs, each log is one more atom of
type 3 at its centre, and every atom gets the columns ``quatw quati quatj quatk shapex shapey
shapez`` (LAMMPS's ellipsoid columns: the orientation and the full extents D, D, L along the
body axes; zero for the spheres, which OVITO then draws by ``radius``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from xml.etree import ElementTree as ET

import h5py
import numpy as np

from jdem import io, outputs
from jdem.scene import scene_config

VIEW_GROUP = "xdmf"
"""Group of the run file that holds the per-frame virtual datasets of the XDMF export."""

XDMF_TYPES = {"f": "Float", "i": "Int", "u": "UInt"}

LOG_TYPE = 3
"""LAMMPS atom type of a log (1 gravel, 2 water: the particle kind + 1)."""

SPHERE_COLUMNS = "id type radius x y z vx vy vz"
LOG_COLUMNS = " quatw quati quatj quatk shapex shapey shapez"
"""The dump's per-atom columns; the second set only in runs with logs."""


def log_axes(orientation) -> np.ndarray:
    """Flume-frame unit vectors (..., 3) of body axis 3, along the log, for unit quaternions
    (w, x, y, z) (..., 4) taking the body frame to the flume frame."""
    w, x, y, z = np.moveaxis(np.asarray(orientation), -1, 0)
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)


def log_half_lengths(offsets, radius) -> np.ndarray:
    """Half the length L/2 [m] of each log (n_logs,): the outer end of its end chain sphere,
    which lies on the cylinder's end face, from body-frame ``offsets`` (n_logs, S, 3) [m] and
    chain-sphere ``radius`` (n_logs,) [m]."""
    return np.abs(np.asarray(offsets)[..., 2]).max(-1) + np.asarray(radius)


def log_ends(position, orientation, half_length) -> np.ndarray:
    """The centres of the logs' two end faces (..., n_logs, 2, 3) [m]: centre -/+ L/2 along
    the axis, from centres (..., n_logs, 3) [m] and orientations (..., n_logs, 4)."""
    reach = np.asarray(half_length)[:, None] * log_axes(orientation)
    return np.stack([position - reach, position + reach], -2)


def _output(run_path, out, suffix: str, force: bool) -> Path:
    """The checked export path (default beside the run file): never the run file itself, an
    existing file only with ``force`` (:func:`jdem.outputs.check_output`)."""
    out = Path(out or Path(run_path).with_suffix(suffix))
    inputs = {"run file": run_path}
    outputs.check_output(out, inputs=inputs, force=force, continue_with=None)
    return out


def _frame_views(f, key: str, count: int) -> None:
    """Virtual datasets ``xdmf/KEY/NNNNNN``, one view per frame of ``frames/KEY``."""
    source = f["frames"][key]
    group = f.require_group(f"{VIEW_GROUP}/{key}")
    for k in range(count):
        name = f"{k:06d}"
        layout = h5py.VirtualLayout(shape=source.shape[1:], dtype=source.dtype)
        layout[...] = h5py.VirtualSource(".", source.name, shape=source.shape)[k]
        group.create_virtual_dataset(name, layout)
        group[name].attrs["units"] = source.attrs["units"]


def _item(parent, ds, ref: str, dims=None):
    """An XDMF DataItem for dataset ``ds`` referenced as ``ref`` (FILE:/path)."""
    dims = " ".join(map(str, dims or ds.shape))
    item = ET.SubElement(
        parent,
        "DataItem",
        Dimensions=dims,
        NumberType=XDMF_TYPES[ds.dtype.kind],
        Precision=str(ds.dtype.itemsize),
        Format="HDF",
    )
    item.text = ref
    return item


def _series(domain, f, file_ref: str, name: str, topology, geometry, attributes) -> None:
    """A temporal collection ``name`` of one uniform grid per frame, added to ``domain``.

    Args:
      topology: (XDMF topology type, nodes per element, path of the connectivity dataset).
      geometry: the path of each frame's (nodes, 3) point dataset.
      attributes: (name, XDMF attribute type, centre, paths), ``paths`` one per frame or one
        dataset for every frame.
    """
    kind, nodes, conn = topology
    series = ET.SubElement(
        domain, "Grid", Name=name, GridType="Collection", CollectionType="Temporal"
    )
    times = f["frames/time"][()]
    for k, points in enumerate(geometry):
        grid = ET.SubElement(series, "Grid", Name=f"frame {k}", GridType="Uniform")
        ET.SubElement(grid, "Time", Value=repr(float(times[k])))
        topo = ET.SubElement(
            grid,
            "Topology",
            TopologyType=kind,
            NumberOfElements=str(f[conn].shape[0]),
            NodesPerElement=str(nodes),
        )
        _item(topo, f[conn], f"{file_ref}:{conn}")
        element = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
        _item(element, f[points], f"{file_ref}:{points}")
        for label, attribute_type, centre, paths in attributes:
            path = paths if isinstance(paths, str) else paths[k]
            attribute = ET.SubElement(
                grid, "Attribute", Name=label, AttributeType=attribute_type, Center=centre
            )
            _item(attribute, f[path], f"{file_ref}:{path}")


def _xdmf_tree(f, file_ref: str, count: int) -> ET.Element:
    """The XDMF document of a run file whose ``xdmf`` group is written (:func:`_write_views`)."""
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    views = f[VIEW_GROUP]
    if "log_ends" in views:  # before the particles: meshio reads the last collection
        _series(
            domain,
            f,
            file_ref,
            "logs",
            ("Polyline", 2, views["log_connectivity"].name),
            _names(views, "log_ends", count),
            [
                ("radius", "Scalar", "Node", views["log_radius"].name),
                ("orientation", "Matrix", "Cell", _names(views, "log_orientation", count)),
                ("velocity", "Vector", "Cell", _names(views, "log_velocity", count)),
            ],
        )
    _series(
        domain,
        f,
        file_ref,
        "particles",
        ("Polyvertex", 1, views["connectivity"].name),
        _names(views, "position", count),
        [
            ("radius", "Scalar", "Node", "/particles/radius"),
            ("kind", "Scalar", "Node", "/particles/kind"),
            ("velocity", "Vector", "Node", _names(views, "velocity", count)),
        ],
    )
    return root


def _names(views, key: str, count: int) -> list[str]:
    """Paths of the per-frame datasets ``xdmf/KEY/NNNNNN``."""
    return [views[f"{key}/{k:06d}"].name for k in range(count)]


def write_xdmf(run_path, out=None, force: bool = False) -> Path:
    """Write the XDMF sidecar of a run file (and its frame views into the run file).

    Args:
      run_path: the HDF5 run file (jdem run).
      out: the .xdmf path (default: beside the run file, same name).
      force: replace an existing ``out`` (else :class:`jdem.outputs.OutputError`).
    Returns: the path written.
    """
    out = _output(run_path, out, ".xdmf", force)
    count = int(io.check_run_file(run_path)["frames_written"])
    if count == 0:
        raise io.RunFileError(f"run file {str(run_path)!r} has no frames yet: nothing to export")
    with outputs.lock(run_path):  # the views are written into the run file
        return _write_xdmf(Path(run_path), out, count)


def _write_views(f, count: int) -> None:
    """The ``xdmf`` group: connectivities, per-frame views of ``frames/*`` and, with logs,
    the logs' end-face centres per frame (the only data computed) and node radii."""
    if VIEW_GROUP in f:
        del f[VIEW_GROUP]
    n = f["particles/radius"].shape[0]
    connectivity = np.arange(n, dtype=np.int32)[:, None]
    io.write_dataset(f, f"{VIEW_GROUP}/connectivity", connectivity, "1")
    _frame_views(f, "position", count)
    _frame_views(f, "velocity", count)
    if "logs" not in f:
        return
    n_logs = f["logs/radius"].shape[0]
    pairs = np.arange(2 * n_logs, dtype=np.int32).reshape(n_logs, 2)
    io.write_dataset(f, f"{VIEW_GROUP}/log_connectivity", pairs, "1")
    io.write_dataset(f, f"{VIEW_GROUP}/log_radius", np.repeat(f["logs/radius"][()], 2), "m")
    half = log_half_lengths(f["logs/offsets"][()], f["logs/radius"][()])
    frames = f["frames"]
    ends = log_ends(frames["log_position"][:count], frames["log_orientation"][:count], half)
    ends = ends.astype(frames["log_position"].dtype)
    for k in range(count):
        io.write_dataset(f, f"{VIEW_GROUP}/log_ends/{k:06d}", ends[k].reshape(-1, 3), "m")
    _frame_views(f, "log_orientation", count)
    _frame_views(f, "log_velocity", count)


def _write_xdmf(run_path: Path, out: Path, count: int) -> Path:
    file_ref = os.path.relpath(run_path.resolve(), out.resolve().parent)
    with io.open_run_file(run_path, "r+") as f:
        _write_views(f, count)
        tree = ET.ElementTree(_xdmf_tree(f, file_ref, count))
    ET.indent(tree)

    def write(tmp):
        tree.write(tmp, encoding="utf-8", xml_declaration=True)

    return outputs.replace_atomically(out, write)


def _box(attrs) -> np.ndarray:
    """(3, 2) lower and upper bounds of the flume's domain [m], from the stored scene."""
    cfg = scene_config(attrs["scene_name"], attrs["scene_text"], json.loads(attrs["overrides"]))
    dom = cfg["domain"]
    return np.array([[0.0, dom["length"]], [0.0, dom["width"]], [0.0, dom["height"]]])


def _log_atoms(f, first_id: int):
    """The logs as dump atoms: a function of the frame index giving their rows (n_logs, 16):
    id, type, radius, centre, velocity, orientation (w, x, y, z), extents (D, D, L) [m]."""
    radius = f["logs/radius"][()]
    n_logs = len(radius)
    shape = np.column_stack(
        [2 * radius, 2 * radius, 2 * log_half_lengths(f["logs/offsets"][()], radius)]
    )
    fixed = np.column_stack([first_id + np.arange(n_logs), np.full(n_logs, LOG_TYPE), radius])
    frames = f["frames"]

    def rows(k):
        state = (frames[key][k] for key in ("log_position", "log_velocity", "log_orientation"))
        return np.column_stack([fixed, *state, shape])

    return rows


def _dump_frames(f, box, stream):
    kind = f["particles/kind"][()].astype(int) + 1
    radius = f["particles/radius"][()]
    n = len(radius)
    ids = np.arange(1, n + 1)
    logs = _log_atoms(f, n + 1) if "logs" in f else None
    # spheres: the identity rotation and no aspherical shape (OVITO then uses the radius)
    sphere_extra = np.column_stack([np.ones(n), np.zeros((n, 6))])
    columns = SPHERE_COLUMNS + (LOG_COLUMNS if logs else "")
    n_atoms = n + (f["logs/radius"].shape[0] if logs else 0)
    digits = 17 if f["frames/position"].dtype.itemsize == 8 else 9
    number = f"%.{digits}g"
    header_box = "".join(f"{float(lo)!r} {float(hi)!r}\n" for lo, hi in box)
    for k in range(int(f.attrs["frames_written"])):
        stream.write(
            f"ITEM: TIMESTEP\n{int(f['frames/step'][k])}\nITEM: NUMBER OF ATOMS\n{n_atoms}\n"
            f"ITEM: BOX BOUNDS ff ff ff\n{header_box}"
            f"ITEM: ATOMS {columns}\n"
        )
        table = np.column_stack(
            [ids, kind, radius, f["frames/position"][k], f["frames/velocity"][k]]
        )
        if logs:
            table = np.vstack([np.column_stack([table, sphere_extra]), logs(k)])
        np.savetxt(stream, table, fmt=["%d", "%d"] + [number] * (table.shape[1] - 2))


def write_lammps_dump(run_path, out=None, force: bool = False) -> Path:
    """Write a run file's frames as a LAMMPS text dump (id type radius x y z vx vy vz, and
    with logs quatw quati quatj quatk shapex shapey shapez, the logs as atoms of type 3).

    Args:
      run_path: the HDF5 run file (jdem run).
      out: the dump path (default: beside the run file, suffix .dump).
      force: replace an existing ``out`` (else :class:`jdem.outputs.OutputError`).
    Returns: the path written.
    """
    out = _output(run_path, out, ".dump", force)
    attrs = io.check_run_file(run_path)
    if int(attrs["frames_written"]) == 0:
        raise io.RunFileError(f"run file {str(run_path)!r} has no frames yet: nothing to export")
    box = _box(attrs)

    def write(tmp):
        with io.open_run_file(run_path, "r") as f, open(tmp, "w") as stream:
            _dump_frames(f, box, stream)

    return outputs.replace_atomically(out, write)


FORMATS = {"xdmf": write_xdmf, "lammps-dump": write_lammps_dump}
"""Export formats of ``jdem export --format``."""
