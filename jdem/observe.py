"""Capture profiles: what flume experiments on sabo dams measure.

Each observable has an exact form and, where the exact one is piecewise constant
in the particle positions, a smooth form with a length scale ``width`` [m] for
gradients (``width=None`` gives the exact form). All take one frame's arrays and
are pure JAX, so they work inside ``jax.grad`` and ``jax.vmap`` over frames.

:data:`jdem.data.format.OBSERVABLES` is the one registry of what a measured series may hold:
the name, stored units, coordinate, the profile here it compares with, and, for the
measurements a lab adds at a place (a gauge, a section, a size class), the parameter that
place is given by (:data:`LOCATED`, passed to :func:`make_profiles_fn` as ``at``). Profiles
are recorded once per output interval of the rollout: a series sampled more finely than that
is refused (:func:`sampling_problem`); a 1 kHz force needs ``output_interval <= 1e-3``.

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

from jdem import rigid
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


def _inside(x, lo, hi, width):
    """Membership of x in [lo, hi) (broadcast together): exact, or a product of two sigmoids of
    width ``width``."""
    if width is None:
        return ((x >= lo) & (x < hi)).astype(x.dtype)
    return jax.nn.sigmoid((x - lo) / width) * jax.nn.sigmoid((hi - x) / width)


def _in_bins(x, lo, hi, width):
    """Membership (B, N) of x (N,) in the bins [lo, hi) (B,) (:func:`_inside`)."""
    return _inside(x[None], lo[:, None], hi[:, None], width)


def _highest(top, member, width):
    """Per row of ``member`` (B, N): the largest ``top`` (N,) among the members (0 when none).

    Smooth: a Boltzmann operator over the membership-weighted tops v = member * top and a
    floor at 0, sum v m e^(v / width) / (1 + sum m e^(v / width)): 0 for an empty row, at
    most the largest v, and the exact value as ``width`` -> 0. A particle outside the row
    counts neither its top nor its number."""
    if width is None:
        return jnp.max(jnp.where(member > 0, top[None], 0.0), axis=1)
    v = member * top[None]
    zero = jnp.zeros_like(v[:, :1])
    logits = jnp.concatenate([zero, v / width + jnp.log(member + 1e-30)], axis=1)
    weight = jax.nn.softmax(logits, axis=1)
    return jnp.sum(weight * jnp.concatenate([zero, v], axis=1), axis=1)


def deposit_height(position, radius, kind, bin_edges, width=None):
    """Gravel surface height (top of the highest sphere) in each x bin [m].

    Exact: max of z + r over the gravel whose centre lies in the bin (0 when empty).
    Smooth: :func:`_highest` of z + r weighted by the sigmoid bin membership (width ``width``).
    """
    member = _in_bins(position[:, 0], bin_edges[:-1], bin_edges[1:], width)
    member = jnp.where((kind == GRAVEL)[None], member, 0.0)
    return _highest(position[:, 2] + radius, member, width)


def water_depth(position, radius, kind, gauges, half, width=None):
    """Water surface height above the bed (z = 0) at each gauge x (G,) [m]: the top z + r of
    the highest water particle whose centre lies within ``half`` of the gauge (0: dry), or its
    smooth form (:func:`deposit_height`'s, over the window [x - half, x + half))."""
    member = _in_bins(position[:, 0], gauges - half, gauges + half, width)
    member = jnp.where((kind == WATER)[None], member, 0.0)
    return _highest(position[:, 2] + radius, member, width)


def surface_velocity(position, velocity, radius, kind, sections, half, layer, width=None):
    """Mean x-velocity of the water in the top layer at each section x (S,) [m/s], as PIV
    sees it through the free surface: the water particles whose centre lies within ``half`` of
    the section and whose top z + r is within ``layer`` of the section's surface (its highest
    top, :func:`water_depth`); 0 where the section is dry. Smooth: sigmoid memberships (in x
    and in depth) of width ``width`` and the smooth surface."""
    top = position[:, 2] + radius
    member = _in_bins(position[:, 0], sections - half, sections + half, width)
    member = jnp.where((kind == WATER)[None], member, 0.0)
    surface = _highest(top, member, width)
    depth = top[None] - (surface[:, None] - layer)
    if width is None:
        weight = member * (depth >= 0).astype(top.dtype)
    else:
        weight = member * jax.nn.sigmoid(depth / width)
    total = jnp.sum(weight, axis=1)
    wet = total > 1e-12  # a dry section: 0, and a finite gradient (no 0 / 0)
    mean = jnp.sum(weight * velocity[None, :, 0], axis=1) / jnp.where(wet, total, 1.0)
    return jnp.where(wet, mean, 0.0)


def captured_volume(position, radius, kind, dam_x, classes, width=None):
    """Gravel volume upstream of the dam line in each size class (C, 2) of diameters
    [d_min, d_max) [m^3] (a particle's class is fixed; only its x is smoothed)."""
    d = 2.0 * radius
    in_class = (d[None] >= classes[:, :1]) & (d[None] < classes[:, 1:]) & (kind == GRAVEL)[None]
    v = jnp.where(in_class, volume(radius)[None], 0.0)
    return jnp.sum(v * _upstream_weight(position[:, 0], dam_x, width)[None], axis=1)


def dam_force(pillar_force):
    """Total force of the flow on all pillars, (3,) [N]."""
    return jnp.sum(pillar_force, axis=0)


def end_wall(scene) -> int | None:
    """The index of the flume's downstream end wall among the scene's planes (None: no such
    wall)."""
    names = [plane.name for plane in scene.system.planes]
    return names.index("downstream") if "downstream" in names else None


def _front(position, kind, of, quantile):
    """The ``quantile`` of the x [m] of the particles of kind ``of`` (continuous: a linear
    interpolation between neighbouring particles, so it needs no smooth form)."""
    x = jnp.where(kind == of, position[:, 0], jnp.nan)
    return jnp.nanquantile(x, quantile)


def water_front(position, kind, quantile=0.98):
    """Downstream-most water position: the ``quantile`` of water x [m] (robust to splashes)."""
    return _front(position, kind, WATER, quantile)


def gravel_front(position, kind, quantile=0.98):
    """Downstream-most gravel position, the front of a deposit or a collapse: the ``quantile``
    of gravel x [m] (robust to a few grains rolling ahead). The runout of a column released
    against a wall at x = 0 is this front less the column's length."""
    return _front(position, kind, GRAVEL, quantile)


def gravel_top(position, radius, kind, width=None):
    """Height of the gravel [m]: the top z + r of the highest gravel sphere (a collapsed
    column's final height, at its wall). Smooth: :func:`_highest` over all the gravel."""
    member = (kind == GRAVEL).astype(position.dtype)[None]
    return _highest(position[:, 2] + radius, member, width)[0]


def captured_logs(log_position, dam_x, width=None):
    """Number of logs whose centre of mass is upstream of the dam line x = dam_x [-]
    (:func:`captured_fraction`'s capture; smooth: the sum of the sigmoid weights)."""
    return jnp.sum(_upstream_weight(log_position[:, 0], dam_x, width))


def captured_log_fraction(log_position, log_volume, dam_x, width=None):
    """Fraction of the log volume (``log_volume`` (L,) [m^3]) whose log has its centre of
    mass upstream of the dam line [-]."""
    weight = _upstream_weight(log_position[:, 0], dam_x, width)
    return jnp.sum(log_volume * weight) / jnp.sum(log_volume)


def log_axis(log_orientation):
    """Unit vectors (L, 3) along the logs' axes (body axis 3) in the flume frame [-]."""
    e3 = jnp.zeros(log_orientation.shape[:-1] + (3,), log_orientation.dtype).at[..., 2].set(1.0)
    return rigid.rotate(log_orientation, e3)


def log_alignment(log_position, log_orientation, log_length, dam_x, width=None):
    """How end-on the logs at the dam lie [-]: the mean |cos| of the angle between a log's
    axis and the flow direction x, 1 end-on (a log that can pass a gap), 0 across the flow (the
    way a log jams the pillars; an upright log also reads 0).

    A log is at the dam while its centre of mass lies within one of its own lengths
    ``log_length`` (L,) [m] upstream of the dam line, dam_x - length <= x < dam_x (membership
    exact, or sigmoid edges of width ``width``). The mean is over at least one log,
    sum(m |cos|) / max(sum m, 1): the plain mean of the logs at the dam, 0 when none is there
    (smooth: it falls continuously to 0 as the last log leaves, with finite gradients)."""
    x = log_position[:, 0]
    member = _inside(x, dam_x - log_length, dam_x, width)
    cos = jnp.abs(log_axis(log_orientation)[:, 0])
    return jnp.sum(member * cos) / jnp.maximum(jnp.sum(member), 1.0)


def log_lengths(logs) -> np.ndarray:
    """Length [m] of each log of :class:`jdem.state.Logs`, end face to end face: the span of
    its chain's end centres (:func:`jdem.rigid.chain_offsets`) plus one diameter."""
    offsets, radius = np.asarray(logs.offsets), np.asarray(logs.radius)
    return 2.0 * np.abs(offsets[..., 2]).max(-1) + 2.0 * radius


def log_volumes(logs) -> np.ndarray:
    """Volume [m^3] of each log's cylinder, pi r^2 L."""
    return np.pi * np.asarray(logs.radius) ** 2 * log_lengths(logs)


def _log_pose(frame):
    """The logs' centres (L, 3) [m] and orientations (L, 4) of ``frame``: a State (its
    ``logs``) or a frame of :class:`jdem.Frames` (``log_position``, ``log_orientation``)."""
    logs = getattr(frame, "logs", None)
    if logs is not None:
        return logs.position, logs.orientation
    return frame.log_position, frame.log_orientation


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
    "end_wall_force": "N",
    "water_front": "m",
    "deposit_height": "m",
    "water_depth": "m",
    "surface_velocity": "m/s",
    "captured_volume": "m^3",
    "gravel_front": "m",
    "gravel_top": "m",
    "captured_logs": "1",
    "captured_log_fraction": "1",
    "log_alignment": "1",
}
"""Every profile :func:`make_profiles_fn` can give, with its units."""

LOCATED = {
    "water_depth": "gauge positions x [m], (G,)",
    "surface_velocity": "section positions x [m], (S,)",
    "captured_volume": "size classes [d_min, d_max) of the gravel diameter [m], (C, 2)",
}
"""The profiles given at places a lab chooses: what their ``at`` holds; the profile has one
value per place."""


def sampling_problem(name: str, times, output_interval: float, tolerance: float = 0.0) -> str:
    """Why a time series is sampled more finely than a run records its profiles ("" if it is
    not): the profiles exist once per ``output_interval`` [s] (the frame interval, a whole
    number of steps: it may differ from the requested one by up to a step, ``tolerance`` [s]),
    and a finer series would compare with a linear interpolation between frames, not with the
    simulated model (which cuts an impact peak)."""
    gaps = np.diff(np.asarray(times, float))
    if not len(gaps) or gaps.min() >= output_interval - tolerance - 1e-12:
        return ""
    return (
        f"the scene's output frames are {output_interval:.4g} s apart, coarser than the "
        f"{gaps.min():.4g} s spacing of series {name!r}: the model would be interpolated "
        f"between frames; set output_interval <= {gaps.min():.4g} in the experiment's `set` "
        "table (or the scene), or sample the data more coarsely"
    )


def _existing(scene) -> dict:
    """{profile: whether it exists for ``scene``} for every profile of PROFILE_UNITS."""
    ng, nw, nl = scene.system.n_gravel, scene.system.n_water, scene.system.n_logs
    dam = dam_line(scene) is not None
    return {
        "captured_fraction": dam and ng > 0,
        "outflow_volume": dam and nw > 0,
        "pillar_force": bool(scene.system.pillars),
        "end_wall_force": end_wall(scene) is not None,
        "water_front": nw > 0,
        "deposit_height": ng > 0,
        "water_depth": nw > 0,
        "surface_velocity": nw > 0,
        "captured_volume": dam and ng > 0,
        "gravel_front": ng > 0,
        "gravel_top": ng > 0,
        "captured_logs": dam and nl > 0,
        "captured_log_fraction": dam and nl > 0,
        "log_alignment": dam and nl > 0,
    }


def available_profiles(scene) -> tuple[str, ...]:
    """The profiles that exist for ``scene`` (a dam line for capture, water for the front...)
    and need no place (:data:`LOCATED`): those a run file stores."""
    return tuple(n for n, ok in _existing(scene).items() if ok and n not in LOCATED)


def _places(name, value, dtype):
    """The ``at`` of located profile ``name`` as an array, checked (ValueError naming it)."""
    arr = np.asarray(value, float)
    shape_ok = arr.ndim == 2 and arr.shape[1] == 2 if name == "captured_volume" else arr.ndim == 1
    if not shape_ok or not len(arr) or not np.all(np.isfinite(arr)):
        raise ValueError(f"at[{name!r}] = {value!r}: expected {LOCATED[name]}")
    if name == "captured_volume" and np.any(arr[:, 1] <= arr[:, 0]):
        raise ValueError(f"at[{name!r}] = {value!r}: each class needs d_min < d_max [m]")
    return jnp.asarray(arr, dtype)


def make_profiles_fn(scene, width=None, names=None, edges=None, at=None):
    """Return ``profiles_fn(frame) -> {name: array}``, the capture profiles of one frame.

    Args:
      scene: the Scene (kinds, radii, dam line, flume length).
      width: smoothing length [m] of the piecewise-constant profiles, None for exact.
      names: profiles to compute (default :func:`available_profiles`); see PROFILE_UNITS.
      edges: deposit bin edges [m] (default :func:`deposit_edges`).
      at: {located profile: its places} (:data:`LOCATED`), for each located name asked for.
    ``frame`` needs ``position`` (N, 3), for the dam force ``pillar_force`` (K, 3), for the
    force on the end wall ``wall_force`` (planes, 3), for the surface velocity ``velocity``
    (N, 3), for the log profiles the logs' centres and orientations (:func:`_log_pose`);
    "pillar_force" is the total (3,) force on the dam [N], "end_wall_force" the (3,) force of
    the particles on the downstream wall [N], "deposit_height" one value per bin, a located
    profile one value per place. The gauge and section windows are one water diameter wide
    (the largest water radius either side), the surface layer one water diameter deep.
    """
    names = available_profiles(scene) if names is None else tuple(names)
    exists = _existing(scene)
    missing = [n for n in names if not exists.get(n, False)]
    if missing:
        have = [n for n, ok in exists.items() if ok]
        raise ValueError(
            f"profiles {sorted(missing)} do not exist for scene {scene.name!r} "
            f"(available: {', '.join(have)})"
        )
    at = dict(at or {})
    unplaced = [n for n in names if n in LOCATED and n not in at]
    if unplaced:
        raise ValueError(
            f"profiles {unplaced} need their places: at = {{name: {LOCATED[unplaced[0]]}}}"
        )
    kind = jnp.asarray(scene.kind)
    radius = scene.state.particles.radius
    dtype = radius.dtype
    places = {n: _places(n, at[n], dtype) for n in names if n in LOCATED}
    water_r = np.asarray(radius)[np.asarray(scene.kind) == WATER]
    half = float(water_r.max()) if len(water_r) else 0.0
    dam_x = dam_line(scene)
    wall = end_wall(scene)
    quantile = scene.config["observe"]["front_quantile"]
    bins = jnp.asarray(deposit_edges(scene) if edges is None else edges, dtype)
    logs = scene.state.logs if scene.system.n_logs else None
    log_length = None if logs is None else jnp.asarray(log_lengths(logs), dtype)
    log_volume = None if logs is None else jnp.asarray(log_volumes(logs), dtype)
    laws = {
        "captured_fraction": lambda f: captured_fraction(f.position, radius, kind, dam_x, width),
        "outflow_volume": lambda f: outflow_volume(f.position, radius, kind, dam_x, width),
        "pillar_force": lambda f: dam_force(f.pillar_force),
        "end_wall_force": lambda f: f.wall_force[wall],
        "water_front": lambda f: water_front(f.position, kind, quantile),
        "deposit_height": lambda f: deposit_height(f.position, radius, kind, bins, width),
        "water_depth": lambda f: water_depth(
            f.position, radius, kind, places["water_depth"], half, width
        ),
        "surface_velocity": lambda f: surface_velocity(
            f.position, f.velocity, radius, kind, places["surface_velocity"], half, 2 * half, width
        ),
        "captured_volume": lambda f: captured_volume(
            f.position, radius, kind, dam_x, places["captured_volume"], width
        ),
        "gravel_front": lambda f: gravel_front(f.position, kind, quantile),
        "gravel_top": lambda f: gravel_top(f.position, radius, kind, width),
        "captured_logs": lambda f: captured_logs(_log_pose(f)[0], dam_x, width),
        "captured_log_fraction": lambda f: captured_log_fraction(
            _log_pose(f)[0], log_volume, dam_x, width
        ),
        "log_alignment": lambda f: log_alignment(*_log_pose(f), log_length, dam_x, width),
    }

    def profiles_fn(frame) -> dict:
        return {name: laws[name](frame) for name in names}

    return profiles_fn


def profiles(scene, frames) -> tuple[dict, dict]:
    """Time series of every capture profile for recorded ``frames`` (NumPy arrays).

    ``frames`` has ``time``, (with particles) ``position``, ``wall_force``, (with pillars)
    ``pillar_force`` and (with logs) ``log_position`` and ``log_orientation``; the deposit
    profile is given at the scene's ``observe.deposit_times``. Returns (data, units) for the
    HDF5 group ``profiles``.
    """
    time = np.asarray(frames["time"])
    frame = _FrameArrays(
        position=_optional(frames, "position"),
        pillar_force=jnp.asarray(frames.get("pillar_force", np.zeros((len(time), 0, 3)))),
        wall_force=jnp.asarray(frames.get("wall_force", np.zeros((len(time), 0, 3)))),
        log_position=_optional(frames, "log_position"),
        log_orientation=_optional(frames, "log_orientation"),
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


def _optional(frames, key):
    """``frames[key]`` as a JAX array, None when the frames have none (a scene without logs)."""
    return jnp.asarray(frames[key]) if key in frames else None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _FrameArrays:
    pillar_force: jax.Array
    wall_force: jax.Array
    position: jax.Array | None = None  # None in a scene of logs alone
    log_position: jax.Array | None = None
    log_orientation: jax.Array | None = None


FRAME_KEYS = ("time", "position", "pillar_force", "wall_force", "log_position", "log_orientation")
"""The recorded frames the profiles are computed from."""


def write_profiles(writer, scene):
    """Compute the profiles from the frames in the writer's file and store them."""
    writer.file.flush()
    f: h5py.File = writer.file
    frames = {key: f["frames"][key][()] for key in FRAME_KEYS if key in f["frames"]}
    data, units = profiles(scene, frames)
    writer.write_group("profiles", data, units)
