"""Scene files (TOML) -> validated :class:`Scene`: static System, Params, initial State.

All checks run here, on the host, before anything is compiled. See docs/SCENE.md
for the file format. Coordinates are in the flume frame: x downstream along the
bed, y across, z normal to the bed; the bed slope tilts gravity.

The steps live in their own modules: the schema (:mod:`jdem.scene_spec`), ``--set``
overrides (:mod:`jdem.overrides`), placement of walls, pillars and particles
(:mod:`jdem.placement`), contact coefficients (:mod:`jdem.materials`), term choice
(:mod:`jdem.terms`), the time step (:mod:`jdem.timestep`) and the initial state
(:mod:`jdem.initial`). This module reads the file and joins them.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from jdem import placement, precision, stability, timestep
from jdem.initial import initial_state
from jdem.materials import contact_params, water_params
from jdem.overrides import apply_overrides, parse_override
from jdem.params import Params, as_arrays
from jdem.scene_spec import TOP
from jdem.schema import SceneError, check_table
from jdem.state import State
from jdem.system import GRAVEL, WATER, System
from jdem.terms import list_cutoffs, select_terms
from jdem.validate import ParamsError, validate_params

__all__ = [
    "Scene",
    "SceneError",
    "apply_overrides",
    "build_scene",
    "dumps_toml",
    "initial_state",
    "load_scene",
    "load_scene_text",
    "parse_override",
    "read_scene_text",
    "scene_config",
    "shipped_scenes",
]


@dataclasses.dataclass
class Scene:
    """A validated scene, ready to run.

    Attributes:
      name: scene name; text: the scene file text; config: validated dict (overrides applied);
      overrides: the "key=value" overrides; system; params; state: initial State;
      kind: (N,) 0 gravel / 1 water; n_frames: frames to record; limit: the
      stability limit that bounds dt; warnings: conditions that run but deserve attention.
    """

    name: str
    text: str
    config: dict
    overrides: dict
    system: System
    params: Params
    state: State
    kind: np.ndarray
    n_frames: int
    limit: stability.Limit
    warnings: tuple[str, ...] = ()

    @property
    def dt(self) -> float:
        return float(self.params.dt)


def shipped_scenes() -> list[str]:
    return sorted(
        p.name[:-5] for p in resources.files("jdem.scenes").iterdir() if p.name.endswith(".toml")
    )


def read_scene_text(name_or_path: str | Path | dict) -> tuple[str, str]:
    """(name, text) of a scene file path, a shipped scene name or a scene dict."""
    if isinstance(name_or_path, dict):
        return "inline", dumps_toml(name_or_path)
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise SceneError(f"scene file {str(path)!r} does not exist")
        if path.is_dir():
            raise SceneError(f"scene path {str(path)!r} is a directory; give a .toml file")
        try:
            return path.stem, path.read_text()
        except (OSError, UnicodeDecodeError) as err:
            raise SceneError(f"scene file {str(path)!r} cannot be read: {err}") from err
    shipped = resources.files("jdem.scenes").joinpath(f"{name_or_path}.toml")
    if not shipped.is_file():
        raise SceneError(
            f"scene {name_or_path!r}: no such file and no shipped scene of that name "
            f"(shipped: {', '.join(shipped_scenes())})"
        )
    return str(name_or_path), shipped.read_text()


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f'"{k}" = {_toml_value(x)}' for k, x in v.items()) + "}"
    return repr(float(v)) if isinstance(v, float) else str(v)


def dumps_toml(d: dict) -> str:
    """TOML text of a scene dict (inline tables), so an in-memory scene is stored like a file."""
    return "\n".join(f'"{k}" = {_toml_value(v)}' for k, v in d.items()) + "\n"


def load_scene(name_or_path: str | Path | dict, overrides: dict | None = None, **kw) -> Scene:
    """Load, validate and initialise a scene.

    Args:
      name_or_path: a shipped scene name ("sabo_dam_seed"), a .toml path, or a dict with
        the same structure as a scene file.
      overrides: {"dotted.key": value}; keyword arguments are top-level overrides.
    Raises:
      SceneError naming the field and the value, before any compilation.
    """
    name, text = read_scene_text(name_or_path)
    return load_scene_text(name, text, {**(overrides or {}), **kw})


def scene_config(name: str, text: str, overrides: dict) -> dict:
    """The validated config dict of scene ``text`` with ``overrides`` (no placement yet)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"scene {name!r} is not valid TOML: {err}") from err
    return check_table("", apply_overrides(raw, overrides), TOP)


def load_scene_text(name: str, text: str, overrides: dict) -> Scene:
    """:func:`load_scene` of a scene file's text (e.g. the one stored in a run file)."""
    cfg = scene_config(name, text, overrides)
    precision.set_precision(cfg["precision"])
    return build_scene(name, text, cfg, overrides)


def _system(cfg, terms, law, planes, pillars, radius, kind, stride, logs) -> System:
    """The static System of a placed scene (``logs``: :func:`jdem.placement.place_logs`)."""
    ng, nw = int(np.sum(kind == GRAVEL)), int(np.sum(kind == WATER))
    nb, dom = cfg["neighbor"], cfg["domain"]
    r_g = float(radius[kind == GRAVEL].max()) if ng else 0.0
    r_w = float(radius[kind == WATER].max()) if nw else 0.0
    sizes = radius if len(radius) else logs["radius"]  # a scene of logs alone: theirs
    margin = 2 * 2 * float(sizes.max())
    return System(
        n_gravel=ng,
        n_water=nw,
        planes=planes,
        pillars=pillars,
        terms=terms,
        law=law,
        clip_tension=cfg["contact"]["no_tension"],
        domain_lo=(-margin, -margin, -margin),
        domain_hi=(dom["length"] + margin, dom["width"] + margin, dom["height"] + margin),
        cutoffs=list_cutoffs(terms, r_g, r_w, 0.0 if logs is None else float(logs["radius"].max())),
        skin=nb["skin"] or 0.25 * 2 * float(sizes.min()),
        capacity_multiplier=nb["capacity_multiplier"],
        min_capacity=nb["min_capacity"],
        cell_list={"on": True, "off": False, "auto": ng + nw > 2000}[nb["cell_list"]],
        stride=stride,
        chunk_frames=cfg["chunk_frames"],
        precision=cfg["precision"],
        radius_max=(r_g, r_w),
        n_logs=0 if logs is None else len(logs["mass"]),
        log_spheres=0 if logs is None else logs["present"].shape[1],
        log_radius=0.0 if logs is None else float(logs["radius"].max()),
    )


def _params(cfg, dt, contact, has_water) -> Params:
    """The traced Params of a scene, in its precision (every value must survive the cast)."""
    theta, g = math.radians(cfg["slope_deg"]), cfg["gravity"]
    with warnings.catch_warnings():  # an overflowing cast is reported below, by name
        warnings.simplefilter("ignore", RuntimeWarning)
        params = as_arrays(
            Params(
                dt=dt,
                gravity=np.array([g * math.sin(theta), 0.0, -g * math.cos(theta)]),
                contact=contact,
                water=water_params(cfg) if has_water else None,
            ),
            precision.dtype(cfg["precision"]),
        )
    try:
        validate_params(params, params, where="")
    except ParamsError as err:
        raise SceneError(f"{err} in {cfg['precision']}: {OUT_OF_RANGE}") from err
    return params


OUT_OF_RANGE = "out of the precision's range; use precision = 'float64' or values in range"


def _check_particles(radius, mass, name: str, where="particles", inertia=None):
    """SceneError when radii or masses (or the logs' moments of inertia) do not survive the
    cast to the scene precision."""
    dtype = precision.dtype(name)
    checked = [("radius", radius), ("mass", mass)] + (
        [] if inertia is None else [("moment of inertia", np.ravel(inertia))]
    )
    for what, values in checked:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            cast = np.asarray(values).astype(dtype)
        if not np.all(np.isfinite(cast) & (cast > 0)):
            raise SceneError(
                f"{where}: a {what} of {values[~(np.isfinite(cast) & (cast > 0))][0]:.4g} "
                f"is 0 or inf in {name} (check diameter and density): {OUT_OF_RANGE}"
            )


MAX_DEPOSIT_BINS = 100_000
"""Most deposit-profile bins along the flume (observe.deposit_bin)."""


def _check_sizes(cfg, n: int):
    """SceneError for list widths or profile bins that would allocate absurd arrays."""
    nb, obs = cfg["neighbor"], cfg["observe"]
    if nb["min_capacity"] > max(n, 12):
        raise SceneError(
            f"neighbor.min_capacity = {nb['min_capacity']!r}: more slots than the scene's "
            f"{n} particles; give at most {max(n, 12)}"
        )
    bins = cfg["domain"]["length"] / obs["deposit_bin"]
    if bins > MAX_DEPOSIT_BINS:
        raise SceneError(
            f"observe.deposit_bin = {obs['deposit_bin']!r}: {bins:.3g} bins over the "
            f"{cfg['domain']['length']} m flume, more than {MAX_DEPOSIT_BINS}; give a larger bin"
        )


def _moving(centre, velocity, logs):
    """Centres (n, 3) [m] and velocities (n, 3) [m/s] of every particle and log."""
    if logs is None:
        return centre, velocity
    return (
        np.concatenate([centre, logs["position"]]),
        np.concatenate([velocity, logs["velocity"]]),
    )


def build_scene(name: str, text: str, cfg: dict, overrides: dict) -> Scene:
    """Turn a validated config into System, Params and the initial State."""
    placement.check_counts(cfg)
    radius, kind, centre, velocity, density = placement.place_blocks(cfg)
    ng, nw = int(np.sum(kind == GRAVEL)), int(np.sum(kind == WATER))
    _check_sizes(cfg, ng + nw)
    if nw and cfg["water"] is None:
        raise SceneError(
            "water: a [water] table (eta_w, eta_g, s_E) is required for water particles"
        )
    planes, pillars = placement.planes(cfg), placement.pillars(cfg)
    placement.check_inside(centre, radius, planes, pillars, placement.faces(cfg))
    placement.check_overlaps(centre, radius)
    logs = placement.place_logs(cfg, centre, radius, pillars)
    n_logs = 0 if logs is None else len(logs["mass"])
    if logs is not None:
        _check_particles(logs["radius"], logs["mass"], cfg["precision"], "logs", logs["inertia"])
        spheres = placement.log_spheres_at(logs)[logs["present"].reshape(-1)]
        reach = np.repeat(logs["radius"], logs["present"].sum(1))
        placement.check_inside(spheres, reach, planes, (), placement.faces(cfg), what="log sphere")
    contact, raw_contact, law = contact_params(cfg, ng > 0, n_logs > 0)
    log_water = (
        () if logs is None else ("impermeable" if i else "drag" for i in logs["impermeable"])
    )
    terms = select_terms(ng, nw, planes, pillars, raw_contact, n_logs, log_water)
    mass = density * 4.0 / 3.0 * np.pi * radius**3
    _check_particles(radius, mass, cfg["precision"])

    v_scale = timestep.speed_scale(cfg, *_moving(centre, velocity, logs))
    limits = timestep.limits(
        cfg, raw_contact, law, radius, kind, mass, centre, v_scale, terms, logs
    )
    limit = stability.critical_dt(limits) if limits else stability.Limit("none", np.inf, "")
    dt = timestep.choose_dt(cfg, limit)
    stride, n_frames, frames_warning = timestep.output_frames(cfg, dt)
    system = _system(cfg, terms, law, planes, pillars, radius, kind, stride, logs)
    dtype = precision.dtype(cfg["precision"])
    notes = timestep.warnings(
        cfg, raw_contact, law, radius, kind, mass, v_scale, dt, terms, cfg["precision"]
    ) + ([frames_warning] if frames_warning else [])
    return Scene(
        name=name,
        text=text,
        config=cfg,
        overrides=overrides,
        system=system,
        params=_params(cfg, dt, contact, nw > 0),
        state=initial_state(system, centre, velocity, radius, mass, dtype, logs),
        kind=kind,
        n_frames=n_frames,
        limit=limit,
        warnings=tuple(notes),
    )
