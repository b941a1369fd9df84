"""Logs in the pictures and in the exports (docs/OUTPUT.md), checked against the run's data.

The projected outline of a cylinder is compared with its analytic support function; the
drawing of a frame with logs differs from the one without only where the logs lie. A small
driftwood run (three logs in random orientations) is exported: the LAMMPS dump's text and the
XDMF's XML and HDF5 datasets are read back (the XDMF also by meshio) and the logs' centres,
orientations, velocities, radii and end faces compared with the run file and with the scene's
log length.
"""

import math
import os
from xml.etree import ElementTree as ET

import h5py
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pytest

import jdem
from jdem import cli, export, plot, rigid

meshio = pytest.importorskip("meshio")

LENGTH, DIAMETER = 0.030, 0.006
"""The driftwood scene's logs [m]."""

SMALL_DRIFTWOOD = {
    "particles.0.counts": [3, 3, 3],
    "particles.1.count": 30,
    "logs.0.count": 3,
    "logs.0.axis": "random",
    "duration": 0.006,
    "output_interval": 0.002,
    "chunk_frames": 2,
}


def _random_logs(n, seed=0):
    """Centres [m], unit axes, L/2 and R [m] of ``n`` logs in random orientations."""
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    centres = rng.uniform(0.02, 0.08, (n, 3))
    return centres, q, rng.uniform(0.005, 0.03, n), rng.uniform(0.002, 0.006, n)


def test_log_axes_is_the_rotated_body_axis():
    _, q, _, _ = _random_logs(50)
    e3 = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0]), (50, 3))
    expected = np.asarray(rigid.rotate(jnp.asarray(q, jnp.float32), e3.astype(jnp.float32)))
    np.testing.assert_allclose(export.log_axes(q), expected, atol=2e-6)


@pytest.mark.parametrize("view", ["side", "plan"])
def test_log_outline_has_the_cylinders_support_function(view):
    """For every direction u of the view's plane, max over the outline of u.p equals the
    projected cylinder's support c.u + L/2 |a.u| + R sqrt(1 - (a.u)^2), less at most the
    sampling's chord error R (1 - cos(dphi / 2)), dphi = pi / (points - 1)."""
    centres, q, half, radius = _random_logs(40, seed=1)
    axes = export.log_axes(q)
    axes[0] = [0.0, 1.0, 0.0] if view == "side" else [0.0, 0.0, 1.0]  # one seen end-on
    outline = plot.log_outlines(centres, axes, half, radius, view)
    shown = [0, 2] if view == "side" else [0, 1]
    angle = np.linspace(0.0, 2 * np.pi, 360, endpoint=False)
    u = np.zeros((360, 3))
    u[:, shown[0]], u[:, shown[1]] = np.cos(angle), np.sin(angle)
    au = axes @ u.T  # (logs, directions)
    exact = centres @ u.T + half[:, None] * np.abs(au) + radius[:, None] * np.sqrt(1 - au**2)
    drawn = np.einsum("lpk,dk->lpd", outline, u[:, shown]).max(1)
    chord = radius[:, None] * (1 - math.cos(0.5 * np.pi / (plot.CAP_POINTS - 1)))
    assert np.all(drawn <= exact + 1e-12)
    assert np.all(drawn >= exact - chord - 1e-12)


def test_log_along_the_flume_is_a_rectangle_and_end_on_a_disc():
    centres = np.array([[0.1, 0.03, 0.05], [0.2, 0.03, 0.05]])
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    half, radius = np.array([0.015, 0.015]), np.array([0.003, 0.003])
    side = plot.log_outlines(centres, axes, half, radius, "side")
    np.testing.assert_allclose(side[0].min(0), [0.085, 0.047], atol=1e-15)
    np.testing.assert_allclose(side[0].max(0), [0.115, 0.053], atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(side[1] - [0.2, 0.05], axis=1), 0.003, rtol=1e-12)


def _synthetic_run(with_logs: bool) -> dict:
    """Two gravel spheres, one water sphere and (optionally) two logs, one frame."""
    run = {
        "position": np.array([[[0.05, 0.03, 0.01], [0.07, 0.03, 0.01], [0.09, 0.03, 0.02]]]),
        "kind": np.array([0, 0, 1]),
        "radius": np.array([0.005, 0.005, 0.003]),
        "pillars": {},
    }
    if with_logs:
        tilt = rigid.quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.array(0.6))
        along_x = rigid.quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.array(np.pi / 2))
        run["log_position"] = np.array([[[0.06, 0.03, 0.012], [0.12, 0.04, 0.03]]])
        run["log_orientation"] = np.asarray(jnp.stack([along_x, tilt]))[None].astype(float)
        offsets = np.zeros((2, 3, 3))
        offsets[:, :, 2] = [-0.012, 0.0, 0.012]
        run["logs"] = {"offsets": offsets, "radius": np.array([0.003, 0.003])}
    return run


def _pixels(run, view):
    fig, ax = plt.subplots(figsize=(4, 2), dpi=100)
    plot.draw_view(ax, run, 0, view)
    ax.set_xlim(0.0, 0.16)
    ax.set_ylim(0.0, 0.06)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    transform = ax.transData
    plt.close(fig)
    return image, transform


@pytest.mark.parametrize("view", ["side", "plan"])
def test_logs_are_drawn_where_they_lie_and_nothing_else_changes(view):
    run = _synthetic_run(with_logs=True)
    bare, _ = _pixels(_synthetic_run(with_logs=False), view)
    image, transform = _pixels(run, view)
    logs = run["logs"]
    half = export.log_half_lengths(logs["offsets"], logs["radius"])
    np.testing.assert_allclose(half, LENGTH / 2)
    outline = plot.log_outlines(
        run["log_position"][0],
        export.log_axes(run["log_orientation"][0]),
        half,
        logs["radius"],
        view,
    )
    height = image.shape[0]
    # (row, column) of the pixels that changed beyond the faint antialiasing halo of the
    # outline's stroke (a few levels of 255, up to 3 px out)
    changed = np.argwhere(np.abs(image - bare).max(-1) > 8)
    inside, area = np.zeros(len(changed), bool), 0.0
    for polygon in outline:
        corners = transform.transform(polygon)
        lo, hi = corners.min(0) - 2, corners.max(0) + 2  # the outline's line and antialiasing
        col, row = changed[:, 1] + 0.5, height - changed[:, 0] - 0.5  # pixel centres
        inside |= (col >= lo[0]) & (col <= hi[0]) & (row >= lo[1]) & (row <= hi[1])
        # the log's centre is painted wood
        cx, cy = transform.transform(polygon.mean(0))
        wood = np.array([int(plot.WOOD_COLOUR[i : i + 2], 16) for i in (1, 3, 5)])
        assert np.abs(image[height - int(round(cy)), int(round(cx))] - wood).max() <= 2
        x, y = corners.T
        area += 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    assert inside.all(), "pixels changed outside the logs"
    # wood differs from the background, gravel and water: all of each (disjoint) outline
    assert len(changed) >= 0.9 * area > 100


@pytest.fixture(scope="module")
def driftwood_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "drift.h5"
    scene = jdem.load_scene("sabo_dam_driftwood", SMALL_DRIFTWOOD)
    jdem.run(scene, str(path), progress=False)
    with h5py.File(path, "r") as f:
        data = {key: f["frames"][key][()] for key in f["frames"]}
        data.update({f"logs/{key}": f["logs"][key][()] for key in f["logs"]})
        data["n"] = f["particles/radius"].shape[0]
    assert len(data["time"]) == 3 and data["log_position"].shape == (3, 3, 3)
    return path, data


def _chain_ends(data, k):
    """Flume-frame outer ends of each log's two end chain spheres (L, 2, 3) [m], computed with
    the engine's quaternion rotation (jdem.rigid): the end sphere centres plus R along the
    axis, which the docs put on the cylinder's end faces."""
    q = jnp.asarray(data["log_orientation"][k], jnp.float32)
    offsets = data["logs/offsets"]
    z = offsets[..., 2]
    first, last = z.argmin(1), z.argmax(1)
    rows = np.arange(len(z))
    e3 = np.zeros_like(offsets[:, 0])
    e3[:, 2] = 1.0
    r = data["logs/radius"][:, None]
    out = []
    for index, sign in ((first, -1.0), (last, 1.0)):
        body = offsets[rows, index] + sign * r * e3
        out.append(data["log_position"][k] + np.asarray(rigid.rotate(q, jnp.asarray(body))))
    return np.stack(out, 1)


def test_lammps_dump_carries_the_logs(driftwood_run, tmp_path):
    path, data = driftwood_run
    out = tmp_path / "drift.dump"
    assert cli.main(["export", str(path), "--format", "lammps-dump", "-o", str(out)]) == 0
    lines = out.read_text().splitlines()
    n, n_logs = data["n"], data["log_position"].shape[1]
    block = 9 + n + n_logs
    assert len(lines) == 3 * block
    for k in range(3):
        head = lines[k * block : k * block + 9]
        assert head[1] == str(data["step"][k]) and head[3] == str(n + n_logs)
        columns = head[8].split()[2:]
        assert columns == (
            "id type radius x y z vx vy vz quatw quati quatj quatk shapex shapey shapez".split()
        )
        table = np.array(
            [row.split() for row in lines[k * block + 9 : (k + 1) * block]], dtype=float
        )
        col = {name: i for i, name in enumerate(columns)}
        spheres, logs = table[:n], table[n:]
        np.testing.assert_array_equal(spheres[:, col["id"]], np.arange(1, n + 1))
        np.testing.assert_allclose(spheres[:, col["x"] : col["z"] + 1], data["position"][k])
        np.testing.assert_array_equal(spheres[:, col["quatw"] :], [[1, 0, 0, 0, 0, 0, 0]] * n)
        np.testing.assert_array_equal(logs[:, col["id"]], np.arange(n + 1, n + n_logs + 1))
        np.testing.assert_array_equal(logs[:, col["type"]], 3)
        np.testing.assert_allclose(logs[:, col["radius"]], DIAMETER / 2, rtol=1e-6)
        centre = logs[:, col["x"] : col["z"] + 1]
        np.testing.assert_allclose(centre, data["log_position"][k], rtol=1e-7)
        np.testing.assert_allclose(
            logs[:, col["vx"] : col["vz"] + 1], data["log_velocity"][k], rtol=1e-7, atol=1e-12
        )
        quat = logs[:, col["quatw"] : col["quatk"] + 1]
        np.testing.assert_allclose(quat, data["log_orientation"][k], rtol=1e-7, atol=1e-9)
        shape = logs[:, col["shapex"] :]
        np.testing.assert_allclose(shape, [[DIAMETER, DIAMETER, LENGTH]] * n_logs, rtol=1e-6)
        # the ends an OVITO user gets from the dump: centre -/+ shapez / 2 along q's axis 3
        reach = 0.5 * shape[:, 2:] * export.log_axes(quat)
        ends = np.stack([centre - reach, centre + reach], 1)
        np.testing.assert_allclose(ends, _chain_ends(data, k), atol=1e-7)


def _read(xdmf_dir, item):
    """The array a DataItem ``FILE:/path`` points to."""
    name, dataset = item.text.strip().split(":")
    with h5py.File(os.path.join(xdmf_dir, name), "r") as f:
        return f[dataset][()]


def test_xdmf_carries_the_logs(driftwood_run):
    path, data = driftwood_run
    assert cli.main(["export", str(path), "--format", "xdmf"]) == 0
    xdmf = path.with_suffix(".xdmf")
    domain = ET.parse(xdmf).getroot().find("Domain")
    series = {grid.get("Name"): grid for grid in domain.findall("Grid")}
    assert [grid.get("Name") for grid in domain.findall("Grid")] == ["logs", "particles"]
    n_logs = data["log_position"].shape[1]
    for k, grid in enumerate(series["logs"].findall("Grid")):
        assert float(grid.find("Time").get("Value")) == float(data["time"][k])
        topology = grid.find("Topology")
        assert topology.get("TopologyType") == "Polyline"
        assert (topology.get("NumberOfElements"), topology.get("NodesPerElement")) == (
            str(n_logs),
            "2",
        )
        pairs = _read(path.parent, topology.find("DataItem"))
        points = _read(path.parent, grid.find("Geometry/DataItem"))
        ends = points[pairs]  # (L, 2, 3)
        np.testing.assert_allclose(ends, _chain_ends(data, k), atol=1e-7)
        np.testing.assert_allclose(ends.mean(1), data["log_position"][k], atol=3e-8)
        lengths = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
        np.testing.assert_allclose(lengths, LENGTH, rtol=1e-5)
        attributes = {a.get("Name"): a for a in grid.findall("Attribute")}
        assert {name: a.get("Center") for name, a in attributes.items()} == {
            "radius": "Node",
            "orientation": "Cell",
            "velocity": "Cell",
        }
        radius = _read(path.parent, attributes["radius"].find("DataItem"))
        np.testing.assert_allclose(radius, DIAMETER / 2, rtol=1e-6)
        assert radius.shape == (2 * n_logs,)
        orientation = _read(path.parent, attributes["orientation"].find("DataItem"))
        np.testing.assert_array_equal(orientation, data["log_orientation"][k])
        velocity = _read(path.parent, attributes["velocity"].find("DataItem"))
        np.testing.assert_array_equal(velocity, data["log_velocity"][k])
    # meshio: the particles as before (the last collection), the logs as line cells
    with meshio.xdmf.TimeSeriesReader(xdmf) as reader:
        points, cells = reader.read_points_cells()
        assert cells[0].type == "vertex" and len(cells[0].data) == data["n"]
        np.testing.assert_array_equal(points, data["position"][0])
        reader.collection = list(series["logs"])
        for k in range(3):
            reader.mesh_grid = reader.collection[k]
            points, cells = reader.read_points_cells()
            assert cells[0].type == "line"
            np.testing.assert_allclose(points[cells[0].data], _chain_ends(data, k), atol=1e-7)
            _, point_data, cell_data = reader.read_data(k)
            np.testing.assert_allclose(point_data["radius"], DIAMETER / 2, rtol=1e-6)
            np.testing.assert_array_equal(cell_data["orientation"][0], data["log_orientation"][k])


def test_plot_and_animation_of_a_run_with_logs(driftwood_run, tmp_path):
    path, _ = driftwood_run
    out = tmp_path / "pictures"
    assert cli.main(["plot", str(path), "--out", str(out), "--animate"]) == 0
    assert {p.name for p in out.iterdir()} >= {"snapshots.png", "animation.gif"}
