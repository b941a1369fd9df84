"""XDMF (ParaView) and LAMMPS dump (OVITO) exports, read back by independent readers.

A small version of the seed scene (gravel and water, pillars) runs through ``jdem.run``; its
export is read with meshio's XDMF time-series reader and with ASE's LAMMPS dump reader and
compared with the HDF5 frames.
"""

from xml.etree import ElementTree

import h5py
import numpy as np
import pytest

import jdem
from jdem import cli

ase_io = pytest.importorskip("ase.io")
meshio = pytest.importorskip("meshio")


@pytest.fixture(scope="module")
def seed_run(tmp_path_factory, small_seed):
    path = tmp_path_factory.mktemp("export") / "seed.h5"
    jdem.run(small_seed, str(path), progress=False)
    with h5py.File(path, "r") as f:
        frames = {key: f["frames"][key][()] for key in ("time", "step", "position", "velocity")}
        frames["radius"] = f["particles/radius"][()]
        frames["kind"] = f["particles/kind"][()]
    assert len(frames["time"]) == 3 and set(frames["kind"]) == {0, 1}
    return path, frames


def test_xdmf_export_is_read_back_by_meshio(seed_run):
    path, frames = seed_run
    assert cli.main(["export", str(path), "--format", "xdmf"]) == 0
    xdmf = path.with_suffix(".xdmf")
    grids = ElementTree.parse(xdmf).getroot().find("Domain").findall("Grid")
    assert [grid.get("Name") for grid in grids] == ["particles"]  # no logs, no log grids
    with meshio.xdmf.TimeSeriesReader(xdmf) as reader:
        points, cells = reader.read_points_cells()
        assert reader.num_steps == len(frames["time"])
        assert cells[0].type == "vertex" and len(cells[0].data) == len(frames["radius"])
        np.testing.assert_array_equal(points, frames["position"][0])
        for k in range(reader.num_steps):
            t, point_data, _ = reader.read_data(k)
            assert t == pytest.approx(float(frames["time"][k]), rel=1e-12)
            np.testing.assert_array_equal(point_data["velocity"], frames["velocity"][k])
            np.testing.assert_array_equal(point_data["radius"], frames["radius"])
            np.testing.assert_array_equal(point_data["kind"], frames["kind"])
            reader.mesh_grid = reader.collection[k]  # each frame's own geometry (positions)
            np.testing.assert_array_equal(reader.read_points_cells()[0], frames["position"][k])


def test_lammps_dump_export_is_read_back_by_ase(seed_run, tmp_path):
    from ase import units

    path, frames = seed_run
    out = tmp_path / "seed.dump"
    assert cli.main(["export", str(path), "--format", "lammps-dump", "-o", str(out)]) == 0
    images = ase_io.read(out, index=":", format="lammps-dump-text", units="si")
    assert len(images) == len(frames["time"])
    metre, second = units.m, units.s  # ASE lengths are in Angstrom
    for k, atoms in enumerate(images):
        assert atoms.info["timestep"] == frames["step"][k]
        np.testing.assert_allclose(atoms.positions / metre, frames["position"][k], rtol=1e-6)
        velocity = atoms.get_velocities() * second / metre
        np.testing.assert_allclose(velocity, frames["velocity"][k], rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(atoms.arrays["type"], frames["kind"] + 1)
        cell = np.diag(atoms.cell) / metre
        np.testing.assert_allclose(cell, [0.45, 0.07, 0.30])
    # a run without logs: the sphere columns only (docs/OUTPUT.md)
    assert out.read_text().splitlines()[8] == "ITEM: ATOMS id type radius x y z vx vy vz"
    # the radius column (OVITO's Radius property), read as the plain table it is
    rows = np.loadtxt(out, skiprows=9, max_rows=len(frames["radius"]))
    np.testing.assert_allclose(rows[:, 2], frames["radius"], rtol=1e-7)


def test_export_of_a_missing_file_is_a_user_error(tmp_path, capsys):
    assert cli.main(["export", str(tmp_path / "none.h5"), "--format", "xdmf"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_every_dataset_has_units(seed_run):
    """docs/OUTPUT.md: every dataset carries a ``units`` attribute (walls, pillars, restart)."""
    path, _ = seed_run
    missing = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and "units" not in obj.attrs:
            missing.append(name)

    with h5py.File(path, "r") as f:
        f.visititems(visit)
        for name in ("walls/point", "walls/normal", "walls/names", "pillars/water"):
            assert name in f
        assert f["restart/position"].attrs["units"] == "m"
        assert f["restart/history/gg"].attrs["units"] == "m"
        assert f["restart/nbrs/gg/idx"].attrs["units"] == "1"
    assert missing == []
