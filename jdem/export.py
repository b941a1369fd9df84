"""Interchange: a run file as XDMF (ParaView) or as a LAMMPS dump (OVITO).

``xdmf`` writes ``RUN.xdmf``, a temporal collection of particle grids (polyvertex topology,
positions as points; radius, kind and velocity as point attributes) whose data items point into
the run file. Each frame is an HDF5 virtual dataset ``xdmf/position/NNNNNN`` (and
``xdmf/velocity/...``) in the run file: a view of one row of ``frames/position``, no data
copied, which XDMF readers without hyperslab support (meshio) read as well as ParaView does.

``lammps-dump`` writes ``RUN.dump``, a LAMMPS text dump (``dump custom ... id type radius x y z
vx vy vz``), one block per frame, type 1 gravel and 2 water, in SI units (LAMMPS ``units si``),
box bounds the flume's domain; OVITO and ASE read it.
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


def _output(run_path, out, suffix: str, force: bool) -> Path:
    """The checked export path (default beside the run file): never the run file itself, an
    existing file only with ``force`` (:func:`jdem.outputs.check_output`)."""
    out = Path(out or Path(run_path).with_suffix(suffix))
    inputs = {"run file": run_path}
    outputs.check_output(out, inputs=inputs, force=force, continue_with=None)
    return out


def _frame_views(f, key: str, count: int) -> list[str]:
    """Virtual datasets ``xdmf/KEY/NNNNNN``, one (N, 3) view per frame of ``frames/KEY``."""
    source = f["frames"][key]
    group = f.require_group(f"{VIEW_GROUP}/{key}")
    names = []
    for k in range(count):
        name = f"{k:06d}"
        layout = h5py.VirtualLayout(shape=source.shape[1:], dtype=source.dtype)
        layout[...] = h5py.VirtualSource(".", source.name, shape=source.shape)[k]
        group.create_virtual_dataset(name, layout)
        group[name].attrs["units"] = source.attrs["units"]
        names.append(group[name].name)
    return names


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


def _xdmf_tree(f, file_ref: str, positions, velocities) -> ET.Element:
    n = f["particles/radius"].shape[0]
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    series = ET.SubElement(
        domain, "Grid", Name="particles", GridType="Collection", CollectionType="Temporal"
    )
    times = f["frames/time"][()]
    for k, (pos, vel) in enumerate(zip(positions, velocities, strict=True)):
        grid = ET.SubElement(series, "Grid", Name=f"frame {k}", GridType="Uniform")
        ET.SubElement(grid, "Time", Value=repr(float(times[k])))
        topo = ET.SubElement(
            grid,
            "Topology",
            TopologyType="Polyvertex",
            NumberOfElements=str(n),
            NodesPerElement="1",
        )
        conn = f[f"{VIEW_GROUP}/connectivity"]
        _item(topo, conn, f"{file_ref}:{conn.name}")
        geometry = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
        _item(geometry, f[pos], f"{file_ref}:{pos}")
        for name, path, kind in (
            ("radius", "/particles/radius", "Scalar"),
            ("kind", "/particles/kind", "Scalar"),
            ("velocity", vel, "Vector"),
        ):
            attribute = ET.SubElement(
                grid, "Attribute", Name=name, AttributeType=kind, Center="Node"
            )
            _item(attribute, f[path], f"{file_ref}:{path}")
    return root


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


def _write_xdmf(run_path: Path, out: Path, count: int) -> Path:
    file_ref = os.path.relpath(run_path.resolve(), out.resolve().parent)
    with io.open_run_file(run_path, "r+") as f:
        if VIEW_GROUP in f:
            del f[VIEW_GROUP]
        n = f["particles/radius"].shape[0]
        connectivity = np.arange(n, dtype=np.int32)[:, None]
        io.write_dataset(f, f"{VIEW_GROUP}/connectivity", connectivity, "1")
        positions = _frame_views(f, "position", count)
        velocities = _frame_views(f, "velocity", count)
        tree = ET.ElementTree(_xdmf_tree(f, file_ref, positions, velocities))
    ET.indent(tree)

    def write(tmp):
        tree.write(tmp, encoding="utf-8", xml_declaration=True)

    return outputs.replace_atomically(out, write)


def _box(attrs) -> np.ndarray:
    """(3, 2) lower and upper bounds of the flume's domain [m], from the stored scene."""
    cfg = scene_config(attrs["scene_name"], attrs["scene_text"], json.loads(attrs["overrides"]))
    dom = cfg["domain"]
    return np.array([[0.0, dom["length"]], [0.0, dom["width"]], [0.0, dom["height"]]])


def _dump_frames(f, box, stream):
    kind = f["particles/kind"][()].astype(int) + 1
    radius = f["particles/radius"][()]
    n = len(radius)
    ids = np.arange(1, n + 1)
    digits = 17 if f["frames/position"].dtype.itemsize == 8 else 9
    number = f"%.{digits}g"
    header_box = "".join(f"{float(lo)!r} {float(hi)!r}\n" for lo, hi in box)
    for k in range(int(f.attrs["frames_written"])):
        stream.write(
            f"ITEM: TIMESTEP\n{int(f['frames/step'][k])}\nITEM: NUMBER OF ATOMS\n{n}\n"
            f"ITEM: BOX BOUNDS ff ff ff\n{header_box}"
            f"ITEM: ATOMS id type radius x y z vx vy vz\n"
        )
        table = np.column_stack(
            [ids, kind, radius, f["frames/position"][k], f["frames/velocity"][k]]
        )
        np.savetxt(stream, table, fmt=["%d", "%d"] + [number] * 7)


def write_lammps_dump(run_path, out=None, force: bool = False) -> Path:
    """Write a run file's frames as a LAMMPS text dump (id type radius x y z vx vy vz).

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
