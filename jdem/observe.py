"""Capture profiles (MODEL.md §9): what flume experiments on sabo dams measure.

Each observable has an exact form and, where the exact one is piecewise constant
in the particle positions, a smooth form with a length scale ``width`` [m] for
gradients (``width=None`` gives the exact form). All take one frame's arrays and
are pure JAX, so they work inside ``jax.grad`` and ``jax.vmap`` over frames.
"""

from __future__ import annotations

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from jdem.system import GRAVEL, WATER


def volume(radius):
    return 4.0 / 3.0 * jnp.pi * radius**3


def _upstream_weight(x, dam_x, width):
    """1 upstream of the dam line, 0 downstream (sigmoid of width ``width`` when given)."""
    if width is None:
        return (x < dam_x).astype(x.dtype)
    return jax.nn.sigmoid((dam_x - x) / width)


def captured_fraction(position, radius, kind, dam_x, width=None):
    """Fraction of the gravel volume upstream of the dam line x = dam_x [-]."""
    v = jnp.where(kind == GRAVEL, volume(radius), 0.0)
    return jnp.sum(v * _upstream_weight(position[:, 0], dam_x, width)) / jnp.sum(v)


def outflow_volume(position, radius, kind, dam_x, width=None):
    """Water volume (particle volumes) downstream of the dam line [m^3]."""
    v = jnp.where(kind == WATER, volume(radius), 0.0)
    return jnp.sum(v * (1.0 - _upstream_weight(position[:, 0], dam_x, width)))


def deposit_height(position, radius, kind, bin_edges, width=None):
    """Gravel surface height (top of the highest sphere) in each x bin [m].

    Exact: max of z + r over the gravel whose centre lies in the bin (0 when empty).
    Smooth: a log-sum-exp of z + r with temperature ``width``, weighted by
    sigmoid bin membership.
    """
    x, top = position[:, 0], position[:, 2] + radius
    lo, hi = bin_edges[:-1, None], bin_edges[1:, None]
    gravel = kind == GRAVEL
    if width is None:
        member = (x[None] >= lo) & (x[None] < hi) & gravel[None]
        return jnp.max(jnp.where(member, top[None], 0.0), axis=1)
    member = jax.nn.sigmoid((x[None] - lo) / width) * jax.nn.sigmoid((hi - x[None]) / width)
    member = jnp.where(gravel[None], member, 0.0)
    logits = top[None] / width + jnp.log(member + 1e-30)
    soft = width * jax.nn.logsumexp(logits, axis=1)
    return jnp.maximum(soft, 0.0)


def dam_force(pillar_force):
    """Total force of the flow on all pillars, (3,) [N]."""
    return jnp.sum(pillar_force, axis=0)


def water_front(position, kind, quantile=0.98):
    """Downstream-most water position: the ``quantile`` of water x [m] (robust to splashes)."""
    x = jnp.where(kind == WATER, position[:, 0], jnp.nan)
    return jnp.nanquantile(x, quantile)


def dam_line(scene) -> float | None:
    """x of the dam line: observe.dam_x, else the mean pillar x, else None."""
    x = scene.config["observe"]["dam_x"]
    if x is None and scene.system.pillars:
        x = float(np.mean([p.x for p in scene.system.pillars]))
    return x


def deposit_times(scene) -> np.ndarray:
    times = scene.config["observe"]["deposit_times"]
    if not times:
        times = np.linspace(0.0, scene.n_frames * scene.system.stride * scene.dt, 6)
    return np.asarray(times, float)


def profiles(scene, frames: dict) -> tuple[dict, dict]:
    """Time series of every capture profile for recorded ``frames`` (NumPy dict).

    Returns (data, units) for the HDF5 group ``profiles``.
    """
    kind = jnp.asarray(scene.kind)
    radius = jnp.asarray(frames["radius"])
    position = jnp.asarray(frames["position"])
    time = frames["time"]
    data = {"time": time}
    units = {"time": "s"}
    dam_x = dam_line(scene)
    n_gravel, n_water = scene.system.n_gravel, scene.system.n_water
    if dam_x is not None:
        data["dam_x"] = dam_x
        units["dam_x"] = "m"
        if n_gravel:
            data["captured_fraction"] = jax.vmap(
                lambda x: captured_fraction(x, radius, kind, dam_x)
            )(position)
        if n_water:
            data["outflow_volume"] = jax.vmap(lambda x: outflow_volume(x, radius, kind, dam_x))(
                position
            )
            units["outflow_volume"] = "m^3"
    if scene.system.pillars:
        data["pillar_force"] = np.sum(frames["pillar_force"], axis=1)
        units["pillar_force"] = "N"
    if n_water:
        data["water_front"] = jax.vmap(lambda x: water_front(x, kind))(position)
        units["water_front"] = "m"
    if n_gravel:
        length = scene.config["domain"]["length"]
        edges = np.arange(0.0, length + 1e-12, scene.config["observe"]["deposit_bin"])
        wanted = deposit_times(scene)
        at = np.clip(np.searchsorted(time, wanted), 0, len(time) - 1)
        data["deposit_x"] = 0.5 * (edges[:-1] + edges[1:])
        data["deposit_time"] = time[at]
        data["deposit_height"] = jax.vmap(
            lambda x: deposit_height(x, radius, kind, jnp.asarray(edges))
        )(position[at])
        units.update(deposit_x="m", deposit_time="s", deposit_height="m")
    return {k: np.asarray(v) for k, v in data.items()}, units


def write_profiles(writer, scene):
    """Compute the profiles from the frames in the writer's file and store them."""
    writer.file.flush()
    f: h5py.File = writer.file
    frames = {
        key: f["frames"][key][()]
        for key in ("time", "position", "pillar_force")
        if key in f["frames"]
    }
    frames["radius"] = f["particles/radius"][()]
    data, units = profiles(scene, frames)
    writer.write_group("profiles", data, units)
