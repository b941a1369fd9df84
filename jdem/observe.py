"""Capture profiles (MODEL.md §9): what flume experiments on sabo dams measure.

Each observable has an exact form and, where the exact one is piecewise constant
in the particle positions, a smooth form with a length scale ``width`` [m] for
gradients (``width=None`` gives the exact form). All take one frame's arrays and
are pure JAX, so they work inside ``jax.grad`` and ``jax.vmap`` over frames.

:func:`make_profiles_fn` is the one definition of a scene's profiles (like jax-md's energy
factories): it returns ``profiles_fn(frame) -> {name: value}`` for one frame (a
:class:`jdem.State` or one entry of :class:`jdem.Frames`). The runner maps it exactly over the
stored frames; a calibration loss passes it, smooth, as the rollout's ``record`` so that a long
differentiated run stores observables only, never (F, N, 3) positions.
"""

from __future__ import annotations

import dataclasses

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


def deposit_edges(scene) -> np.ndarray:
    """Bin edges of the deposit profile along the flume [m] (``observe.deposit_bin`` wide)."""
    length = scene.config["domain"]["length"]
    return np.arange(0.0, length + 1e-12, scene.config["observe"]["deposit_bin"])


PROFILE_UNITS = {
    "time": "s",
    "captured_fraction": "1",
    "outflow_volume": "m^3",
    "pillar_force": "N",
    "water_front": "m",
    "deposit_height": "m",
}
"""Every profile :func:`make_profiles_fn` can give, with its units."""


def available_profiles(scene) -> tuple[str, ...]:
    """The profiles that exist for ``scene`` (a dam line for capture, water for the front...)."""
    ng, nw = scene.system.n_gravel, scene.system.n_water
    dam = dam_line(scene) is not None
    have = {
        "captured_fraction": dam and ng > 0,
        "outflow_volume": dam and nw > 0,
        "pillar_force": bool(scene.system.pillars),
        "water_front": nw > 0,
        "deposit_height": ng > 0,
    }
    return tuple(name for name, ok in have.items() if ok)


def make_profiles_fn(scene, width=None, names=None, edges=None):
    """Return ``profiles_fn(frame) -> {name: array}``, the capture profiles of one frame.

    Args:
      scene: the Scene (kinds, radii, dam line, flume length).
      width: smoothing length [m] of the piecewise-constant profiles, None for exact.
      names: profiles to compute (default :func:`available_profiles`); see PROFILE_UNITS.
      edges: deposit bin edges [m] (default :func:`deposit_edges`).
    ``frame`` needs ``position`` (N, 3) and, for the dam force, ``pillar_force`` (K, 3);
    "pillar_force" is the total (3,) force on the dam [N], "deposit_height" one value per bin.
    """
    names = available_profiles(scene) if names is None else tuple(names)
    missing = set(names) - set(available_profiles(scene))
    if missing:
        raise ValueError(
            f"profiles {sorted(missing)} do not exist for scene {scene.name!r} "
            f"(available: {', '.join(available_profiles(scene))})"
        )
    kind = jnp.asarray(scene.kind)
    radius = scene.state.particles.radius
    dam_x = dam_line(scene)
    quantile = scene.config["observe"]["front_quantile"]
    bins = jnp.asarray(deposit_edges(scene) if edges is None else edges, radius.dtype)
    laws = {
        "captured_fraction": lambda f: captured_fraction(f.position, radius, kind, dam_x, width),
        "outflow_volume": lambda f: outflow_volume(f.position, radius, kind, dam_x, width),
        "pillar_force": lambda f: dam_force(f.pillar_force),
        "water_front": lambda f: water_front(f.position, kind, quantile),
        "deposit_height": lambda f: deposit_height(f.position, radius, kind, bins, width),
    }

    def profiles_fn(frame) -> dict:
        return {name: laws[name](frame) for name in names}

    return profiles_fn


def profiles(scene, frames) -> tuple[dict, dict]:
    """Time series of every capture profile for recorded ``frames`` (NumPy arrays).

    ``frames`` has ``time``, ``position`` and (with pillars) ``pillar_force``; the deposit
    profile is given at the scene's ``observe.deposit_times``. Returns (data, units) for the
    HDF5 group ``profiles``.
    """
    time = np.asarray(frames["time"])
    frame = _FrameArrays(
        position=jnp.asarray(frames["position"]),
        pillar_force=jnp.asarray(frames.get("pillar_force", np.zeros((len(time), 0, 3)))),
    )
    names = available_profiles(scene)
    series = jax.vmap(make_profiles_fn(scene, names=[n for n in names if n != "deposit_height"]))
    units = {name: PROFILE_UNITS[name] for name in ("time", *names)}
    extra = {}
    dam_x = dam_line(scene)
    if dam_x is not None:
        extra["dam_x"], units["dam_x"] = dam_x, "m"
    deposit = None
    if "deposit_height" in names:
        edges = deposit_edges(scene)
        at = np.clip(np.searchsorted(time, deposit_times(scene)), 0, len(time) - 1)
        deposit = jax.vmap(make_profiles_fn(scene, names=["deposit_height"], edges=edges))
        extra["deposit_x"] = 0.5 * (edges[:-1] + edges[1:])
        extra["deposit_time"] = time[at]
        units.update(deposit_x="m", deposit_time="s")

    @jax.jit  # one program: op by op, each of its operations would compile on its own
    def compute(frame):
        out = series(frame)
        if deposit is not None:
            out.update(deposit(jax.tree_util.tree_map(lambda a: a[at], frame)))
        return out

    data = {"time": time, **compute(frame), **extra}
    return {k: np.asarray(v) for k, v in data.items()}, units


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _FrameArrays:
    position: jax.Array
    pillar_force: jax.Array


def write_profiles(writer, scene):
    """Compute the profiles from the frames in the writer's file and store them."""
    writer.file.flush()
    f: h5py.File = writer.file
    frames = {
        key: f["frames"][key][()]
        for key in ("time", "position", "pillar_force")
        if key in f["frames"]
    }
    data, units = profiles(scene, frames)
    writer.write_group("profiles", data, units)
