"""Scene files (TOML) -> validated :class:`Scene`: static System, Params, initial State.

All checks run here, on the host, before anything is compiled. See docs/SCENE.md
for the file format. Coordinates are in the flume frame: x downstream along the
bed, y across, z normal to the bed; the bed slope tilts gravity.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from jdem import neighbors, packing, precision, stability
from jdem.forces import ROLL_SUFFIX, pillar_grids
from jdem.params import ContactParams, Params, WaterParams, as_arrays
from jdem.schema import REQUIRED, Field, SceneError, check_table
from jdem.state import Particles, State, healthy
from jdem.system import (
    GRAVEL,
    GRAVEL_GRAVEL,
    GRAVEL_PILLAR,
    GRAVEL_WALL,
    ROLLING,
    ROTATION,
    TANGENTIAL,
    WATER,
    WATER_GRAVEL,
    WATER_PILLAR,
    WATER_PILLAR_DRAG,
    WATER_WALL,
    WATER_WATER,
    Pillar,
    Plane,
    System,
)

WALL_NAMES = ("bed", "left", "right", "upstream", "downstream", "top")
PAIRS = (GRAVEL_GRAVEL, GRAVEL_WALL, GRAVEL_PILLAR)
OVERLAP_TOLERANCE = 1e-3
"""Largest initial overlap accepted, as a fraction of the smallest radius [-]."""

CONTACT = {
    "law": Field("str", "linear", choices=("linear", "hertz")),
    "kn": Field("float", None, positive=True, doc="normal stiffness [N/m]"),
    "kt": Field("float", None, nonnegative=True, doc="tangential stiffness [N/m], default 2/7 kn"),
    "zeta_n": Field("float", 0.2, nonnegative=True),
    "zeta_t": Field("float", None, nonnegative=True),
    "mu": Field("float", 0.5, nonnegative=True),
    "rolling_friction": Field("float", 0.0, nonnegative=True),
    "youngs": Field("float", None, positive=True, doc="Young's modulus [Pa] (hertz)"),
    "poisson": Field("float", 0.25, nonnegative=True),
}
REGION = {"min": Field("vec3", REQUIRED), "max": Field("vec3", REQUIRED)}
DISTRIBUTION = {
    "type": Field("str", REQUIRED, choices=("uniform", "lognormal")),
    "min": Field("float", None, positive=True),
    "max": Field("float", None, positive=True),
    "median": Field("float", None, positive=True),
    "sigma": Field("float", 0.2, positive=True),
}
BLOCK = {
    "kind": Field("str", REQUIRED, choices=("gravel", "water")),
    "diameters": Field("floats", None, positive=True),
    "counts": Field("ints", None, positive=True),
    "diameter": Field("float", None, positive=True),
    "count": Field("int", None, positive=True),
    "distribution": Field("table", None, spec=DISTRIBUTION),
    "density": Field("float", None, positive=True, doc="[kg/m^3]"),
    "region": Field("table", REQUIRED, spec=REGION),
    "packing": Field("str", "cubic", choices=("cubic", "fcc", "random")),
    "spacing": Field("float", 1.0, positive=True),
    "seed": Field("int", 0),
    "jitter": Field("float", 0.0, nonnegative=True, doc="random site offset / pitch"),
    "velocity": Field("vec3", [0.0, 0.0, 0.0]),
}
PILLARS = {
    "diameter": Field("float", REQUIRED, positive=True),
    "x": Field("float", REQUIRED),
    "y": Field("floats", None),
    "count": Field("int", None, positive=True),
    "gap": Field("float", None, positive=True),
    "height": Field("float", None, positive=True),
    "z0": Field("float", 0.0),
    "water": Field("str", "impermeable", choices=("impermeable", "drag")),
}
DOMAIN = {
    "length": Field("float", REQUIRED, positive=True),
    "width": Field("float", REQUIRED, positive=True),
    "height": Field("float", REQUIRED, positive=True),
    "walls": Field("strs", ["bed", "left", "right", "upstream", "downstream"], choices=WALL_NAMES),
}
WATER_SPEC = {
    "eta_w": Field("float", REQUIRED, nonnegative=True, doc="water damping [N s/m^3]"),
    "eta_g": Field("float", REQUIRED, nonnegative=True, doc="water-gravel drag [-]"),
    "s_E": Field("float", 1.0, positive=True, doc="E_w scale [-]"),
    "rho_w": Field("float", 1000.0, positive=True),
}
NEIGHBOR = {
    "skin": Field("float", None, positive=True, doc="Verlet skin [m], default 0.25 d_min"),
    "capacity_multiplier": Field("float", 1.5, positive=True),
    "min_capacity": Field("int", 12, positive=True, doc="smallest candidate-row width"),
    "cell_list": Field("str", "auto", choices=("auto", "on", "off")),
}
OBSERVE = {
    "dam_x": Field("float", None, doc="dam line [m], default: the pillars' x"),
    "deposit_times": Field("floats", [], nonnegative=True),
    "deposit_bin": Field("float", 0.01, positive=True),
    "front_quantile": Field("float", 0.98, positive=True, doc="water front: quantile of x"),
}
TOP = {
    "title": Field("str", ""),
    "description": Field("str", ""),
    "precision": Field("str", "float32", choices=("float32", "float64")),
    "dt": Field("number_or_auto", "auto", positive=True),
    "dt_safety": Field("float", 0.1, positive=True),
    "dt_check": Field("bool", True),
    "duration": Field("float", REQUIRED, positive=True, doc="simulated time [s]"),
    "output_interval": Field("float", None, positive=True),
    "output_stride": Field("int", None, positive=True),
    "chunk_frames": Field("int", 10, positive=True),
    "gravity": Field("float", 9.81, nonnegative=True),
    "slope_deg": Field("float", 0.0),
    "domain": Field("table", REQUIRED, spec=DOMAIN),
    "pillars": Field("tables", [], spec=PILLARS),
    "particles": Field("tables", REQUIRED, spec=BLOCK),
    "contact": Field(
        "table",
        {},
        spec={
            **{p: Field("table", None, spec=CONTACT) for p in PAIRS},
            "no_tension": Field("bool", True),
        },
    ),
    "water": Field("table", None, spec=WATER_SPEC),
    "neighbor": Field("table", {}, spec=NEIGHBOR),
    "observe": Field("table", {}, spec=OBSERVE),
}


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
        return path.stem, path.read_text()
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


def parse_override(item: str) -> tuple[str, object]:
    """'a.b=1e-3' -> ('a.b', 0.001); the value is read as TOML, else as a string."""
    if "=" not in item:
        raise SceneError(f"--set {item!r}: expected KEY=VALUE, e.g. duration=0.05")
    key, raw = item.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def apply_overrides(raw: dict, overrides: dict) -> dict:
    """Set dotted keys ("water.s_E", "particles.0.count") in a copy of the raw scene dict."""
    out = copy.deepcopy(raw)
    for dotted, value in overrides.items():
        node, parts = out, dotted.split(".")
        for depth, part in enumerate(parts[:-1]):
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise SceneError(
                        f"override {dotted}: {where} is not an index of a list of {len(node)}"
                    )
                node = node[int(part)]
            else:
                node = node.setdefault(part, {})
                if not isinstance(node, dict | list):
                    raise SceneError(f"override {dotted}: {where} is not a table")
        last = parts[-1]
        if isinstance(node, list):
            raise SceneError(f"override {dotted}: give an index into {'.'.join(parts[:-1])}")
        node[last] = value
    return out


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
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"scene {name!r} is not valid TOML: {err}") from err
    overrides = {**(overrides or {}), **kw}
    cfg = check_table("", apply_overrides(raw, overrides), TOP)
    precision.set_precision(cfg["precision"])
    return build_scene(name, text, cfg, overrides)


def _pillars(cfg) -> tuple[Pillar, ...]:
    dom, out = cfg["domain"], []
    for i, pc in enumerate(cfg["pillars"]):
        path = f"pillars[{i}]"
        if pc["y"] is not None:
            ys = pc["y"]
        elif pc["count"] is not None and pc["gap"] is not None:
            pitch = pc["diameter"] + pc["gap"]
            ys = [
                dom["width"] / 2 + (k - (pc["count"] - 1) / 2) * pitch for k in range(pc["count"])
            ]
        else:
            raise SceneError(f"{path}: give either y = [...] or count and gap")
        height = pc["height"] if pc["height"] is not None else dom["height"]
        for y in ys:
            if not 0.0 < y < dom["width"]:
                raise SceneError(f"{path}.y = {y!r}: outside the flume width 0..{dom['width']}")
            out.append(
                Pillar(
                    pc["x"], float(y), pc["z0"], pc["z0"] + height, pc["diameter"] / 2, pc["water"]
                )
            )
    return tuple(out)


def _planes(cfg) -> tuple[Plane, ...]:
    L, W, H = (cfg["domain"][k] for k in ("length", "width", "height"))
    table = {
        "bed": ((0, 0, 0), (0, 0, 1)),
        "top": ((0, 0, H), (0, 0, -1)),
        "left": ((0, 0, 0), (0, 1, 0)),
        "right": ((0, W, 0), (0, -1, 0)),
        "upstream": ((0, 0, 0), (1, 0, 0)),
        "downstream": ((L, 0, 0), (-1, 0, 0)),
    }
    names = list(dict.fromkeys(cfg["domain"]["walls"]))
    return tuple(
        Plane(n, tuple(map(float, table[n][0])), tuple(map(float, table[n][1]))) for n in names
    )


def _block_diameters(block, path, rng):
    if block["diameters"] is not None:
        counts = block["counts"]
        if counts is None or len(counts) != len(block["diameters"]):
            raise SceneError(
                f"{path}.counts = {counts!r}: needs one count per diameter "
                f"({len(block['diameters'])})"
            )
        return np.repeat(block["diameters"], counts).astype(float)
    if block["count"] is None:
        raise SceneError(
            f"{path}: give diameters + counts, diameter + count, or distribution + count"
        )
    dist = block["distribution"]
    if block["diameter"] is not None:
        return np.full(block["count"], block["diameter"])
    if dist is None:
        raise SceneError(f"{path}: give diameter or distribution with count")
    if dist["type"] == "uniform":
        if dist["min"] is None or dist["max"] is None or dist["min"] > dist["max"]:
            raise SceneError(
                f"{path}.distribution: uniform needs min <= max, got "
                f"{dist['min']!r}, {dist['max']!r}"
            )
        return rng.uniform(dist["min"], dist["max"], block["count"])
    if dist["median"] is None:
        raise SceneError(f"{path}.distribution: lognormal needs median")
    d = dist["median"] * np.exp(dist["sigma"] * rng.standard_normal(block["count"]))
    return np.clip(d, dist["min"] or 0.0, dist["max"] or np.inf)


def _place_blocks(cfg):
    """Radii, kinds, centres, velocities and densities, gravel blocks first."""
    blocks = sorted(enumerate(cfg["particles"]), key=lambda ib: ib[1]["kind"] != "gravel")
    radius, kind, centre, velocity, density = [], [], [], [], []
    for i, block in blocks:
        path = f"particles[{i}]"
        rng = np.random.default_rng(block["seed"])
        d = _block_diameters(block, path, rng)
        lo, hi = np.asarray(block["region"]["min"]), np.asarray(block["region"]["max"])
        if np.any(hi <= lo):
            raise SceneError(f"{path}.region: max {hi.tolist()} must exceed min {lo.tolist()}")
        rng.shuffle(d)
        try:
            if block["packing"] == "random":
                x = packing.random_fill(d / 2, lo, hi, rng)
            else:
                if block["spacing"] * (1 - 2 * block["jitter"]) < 1:
                    raise SceneError(
                        f"{path}.jitter = {block['jitter']!r}: with spacing "
                        f"{block['spacing']!r} neighbours could overlap; need "
                        f"spacing * (1 - 2 jitter) >= 1"
                    )
                x = packing.lattice_fill(
                    d / 2, lo, hi, block["packing"], block["spacing"], block["jitter"], rng
                )
        except packing.PackingError as err:
            raise SceneError(f"{path}.region = {block['region']}: the region {err}") from err
        rho = block["density"] or (2650.0 if block["kind"] == "gravel" else cfg_water_rho(cfg))
        radius.append(d / 2)
        kind.append(np.full(len(d), GRAVEL if block["kind"] == "gravel" else WATER))
        centre.append(x)
        velocity.append(np.broadcast_to(block["velocity"], x.shape))
        density.append(np.full(len(d), rho))
    cat = np.concatenate
    return cat(radius), cat(kind), cat(centre), cat(velocity), cat(density)


def cfg_water_rho(cfg) -> float:
    return cfg["water"]["rho_w"] if cfg["water"] else 1000.0


def _check_inside(x, r, planes, pillars):
    for pl in planes:
        gap = (x - np.asarray(pl.point)) @ np.asarray(pl.normal)
        bad = np.nonzero(gap < r * (1 - OVERLAP_TOLERANCE))[0]
        if len(bad):
            i = bad[0]
            raise SceneError(
                f"particle {i} at {np.round(x[i], 6).tolist()} (radius {r[i]:.4g} m) "
                f"is outside or through the {pl.name!r} wall (gap {gap[i]:.4g} m); "
                f"move its block's region inside the domain"
            )
    for k, pi in enumerate(pillars):
        z = np.clip(x[:, 2], pi.z0, pi.z1)
        dist = np.linalg.norm(
            x - np.stack([np.full_like(z, pi.x), np.full_like(z, pi.y), z], 1), axis=1
        )
        bad = np.nonzero(dist - pi.radius < r * (1 - OVERLAP_TOLERANCE))[0]
        if len(bad):
            i = bad[0]
            raise SceneError(
                f"particle {i} at {np.round(x[i], 6).tolist()} overlaps pillar {k} at "
                f"x={pi.x}, y={pi.y:.4g}; move its block's region away from the dam"
            )


def _contact_params(cfg, has_gravel):
    out, raw = {}, {}
    base = cfg["contact"].get(GRAVEL_GRAVEL)
    if has_gravel and base is None:
        raise SceneError("contact.gravel-gravel: required for a scene with gravel (kn, mu, ...)")
    for pair in PAIRS:
        c = dict(cfg["contact"].get(pair) or base or {})
        if not c:
            continue
        path = f"contact.{pair}"
        if c["law"] == "linear" and c["kn"] is None:
            raise SceneError(f"{path}.kn: required for the linear law (normal stiffness [N/m])")
        if c["law"] == "hertz" and c["youngs"] is None:
            raise SceneError(f"{path}.youngs: required for the hertz law (Young's modulus [Pa])")
        if c["poisson"] >= 0.5:
            raise SceneError(f"{path}.poisson = {c['poisson']!r}: must be < 0.5")
        if c["zeta_n"] >= 1:
            raise SceneError(f"{path}.zeta_n = {c['zeta_n']!r}: must be < 1 (underdamped contact)")
        c["kn"] = c["kn"] or 0.0
        c["kt"] = 2.0 / 7.0 * c["kn"] if c["kt"] is None else c["kt"]
        c["zeta_t"] = c["zeta_n"] if c["zeta_t"] is None else c["zeta_t"]
        c["youngs"] = c["youngs"] or 0.0
        raw[pair] = c
        out[pair] = ContactParams(
            kn=c["kn"],
            kt=c["kt"],
            zeta_n=c["zeta_n"],
            zeta_t=c["zeta_t"],
            mu=c["mu"],
            mu_roll=c["rolling_friction"],
            youngs=c["youngs"],
            poisson=c["poisson"],
        )
    laws = {c["law"] for c in raw.values()}
    if len(laws) > 1:
        raise SceneError(f"contact: all pairs must use one law, got {sorted(laws)}")
    return out, raw, (laws.pop() if laws else "linear")


def _terms(ng, nw, planes, pillars, raw_contact):
    terms = set()
    if ng:
        if ng > 1:
            terms.add(GRAVEL_GRAVEL)
        if planes:
            terms.add(GRAVEL_WALL)
        if pillars:
            terms.add(GRAVEL_PILLAR)
        if any(c["mu"] > 0 and (c["kt"] > 0 or c["law"] == "hertz") for c in raw_contact.values()):
            terms |= {TANGENTIAL, ROTATION}
        if any(c["rolling_friction"] > 0 for c in raw_contact.values()):
            terms |= {ROLLING, ROTATION}
    if nw:
        if nw > 1:
            terms.add(WATER_WATER)
        if planes:
            terms.add(WATER_WALL)
        if any(p.water == "impermeable" for p in pillars):
            terms.add(WATER_PILLAR)
        if any(p.water == "drag" for p in pillars):
            terms.add(WATER_PILLAR_DRAG)
        if ng:
            terms.add(WATER_GRAVEL)
    return frozenset(terms)


def _limits(cfg, raw_contact, law, radius, kind, mass, centre, velocity, terms):
    """Every stability limit of the scene's laws (see jdem.stability)."""
    g = cfg["gravity"]
    dom = cfg["domain"]
    drop = float(np.max(centre[:, 2])) + dom["length"] * abs(
        math.sin(math.radians(cfg["slope_deg"]))
    )
    v0 = float(np.max(np.linalg.norm(velocity, axis=1), initial=0))
    v_scale = max(math.sqrt(v0**2 + 2 * g * drop), 1e-3)
    limits = []
    gravel = kind == GRAVEL
    if gravel.any():
        m_min = float(mass[gravel].min())
        r_min = float(radius[gravel].min())
        rot = ROTATION in terms
        for pair, c in raw_contact.items():
            if pair not in terms:
                continue
            m_eff = m_min / 2 if pair == GRAVEL_GRAVEL else m_min
            r_eff = r_min / 2 if pair == GRAVEL_GRAVEL else r_min
            limits += stability.gravel_limits(pair, c, law, m_eff, r_eff, v_scale, rot)
    if (~gravel).any():
        wet = ~gravel
        depth = float(np.ptp(centre[wet, 2]) + 2 * radius[wet].max())
        r_g = float(radius[gravel].max()) if gravel.any() else 0.0
        limits += stability.water_limits(
            cfg["water"],
            float(radius[wet].min()),
            float(mass[wet].min()),
            r_g,
            v_scale,
            depth,
            gravel.any(),
        )
    return limits, v_scale


def _warnings(cfg, raw_contact, law, radius, kind, mass, v_scale, dt, terms, precision):
    """Conditions that run but deserve the user's attention (printed by the CLI)."""
    out = []
    gravel = kind == GRAVEL
    if gravel.any() and law == "linear":
        for pair, c in raw_contact.items():
            if pair in terms:
                heaviest = np.argmax(mass[gravel])
                m = float(mass[gravel][heaviest]) / (2.0 if pair == GRAVEL_GRAVEL else 1.0)
                msg = stability.overlap_warning(
                    pair,
                    stability.linear_peak_overlap(m, c["kn"], v_scale),
                    float(radius[gravel][heaviest]),
                )
                if msg:
                    out.append(msg)
    if precision == "float32":
        extent = max(cfg["domain"]["length"], cfg["domain"]["width"], cfg["domain"]["height"])
        slowest = stability.float32_resolution(dt, extent)
        if slowest > stability.RESOLUTION_WARNING * v_scale:
            out.append(
                f"precision = 'float32': with dt = {dt:.3g} s a position step resolves "
                f"only speeds above {slowest:.3g} m/s at x = {extent:g} m "
                f"({slowest / v_scale:.1%} of the speed scale {v_scale:.3g} m/s); slow "
                f"motion is rounded away, use precision = 'float64'"
            )
    return out


def build_scene(name: str, text: str, cfg: dict, overrides: dict) -> Scene:
    """Turn a validated config into System, Params and the initial State."""
    radius, kind, centre, velocity, density = _place_blocks(cfg)
    ng, nw = int(np.sum(kind == GRAVEL)), int(np.sum(kind == WATER))
    if nw and cfg["water"] is None:
        raise SceneError(
            "water: a [water] table (eta_w, eta_g, s_E) is required for water particles"
        )
    planes, pillars = _planes(cfg), _pillars(cfg)
    _check_inside(centre, radius, planes, pillars)
    hit = packing.first_overlap(centre, radius, OVERLAP_TOLERANCE)
    if hit:
        i, j, q = hit
        raise SceneError(
            f"particles {i} and {j} overlap by {q:.4g} m at start "
            f"(more than {OVERLAP_TOLERANCE:g} x the smallest radius); "
            f"check the particle blocks' regions and packing"
        )
    contact, raw_contact, law = _contact_params(cfg, ng > 0)
    terms = _terms(ng, nw, planes, pillars, raw_contact)
    mass = density * 4.0 / 3.0 * np.pi * radius**3

    limits, v_scale = _limits(cfg, raw_contact, law, radius, kind, mass, centre, velocity, terms)
    limit = stability.critical_dt(limits) if limits else stability.Limit("none", np.inf, "")
    if cfg["dt"] == "auto":
        if not np.isfinite(limit.dt):
            raise SceneError(
                "dt = 'auto': the scene has no contact law to set a time step; give dt"
            )
        dt = cfg["dt_safety"] * limit.dt
    else:
        dt = cfg["dt"]
        if cfg["dt_check"] and dt > limit.dt:
            raise SceneError(
                f"dt = {dt!r}: above the stable limit {limit.dt:.4g} s of the "
                f"{limit.term} contact ({limit.detail}); use dt <= {limit.dt:.4g} "
                f'or dt = "auto"'
            )
    if cfg["output_stride"] is not None:
        stride = cfg["output_stride"]
    else:
        interval = cfg["output_interval"] or cfg["duration"] / 50
        stride = max(1, round(interval / dt))
    n_frames = max(1, math.ceil(cfg["duration"] / (stride * dt) - 1e-9))

    nb = cfg["neighbor"]
    skin = nb["skin"] or 0.25 * 2 * float(radius.min())
    r_g = float(radius[kind == GRAVEL].max()) if ng else 0.0
    r_w = float(radius[kind == WATER].max()) if nw else 0.0
    cutoffs = []
    if GRAVEL_GRAVEL in terms:
        cutoffs.append(("gg", 2 * r_g))
    if WATER_WATER in terms:
        cutoffs.append(("ww", 2 * r_w))
    if WATER_GRAVEL in terms:
        cutoffs.append(("wg", r_w + r_g))
    dom = cfg["domain"]
    margin = 2 * 2 * float(radius.max())
    cell_list = {"on": True, "off": False, "auto": ng + nw > 2000}[nb["cell_list"]]
    system = System(
        n_gravel=ng,
        n_water=nw,
        planes=planes,
        pillars=pillars,
        terms=terms,
        law=law,
        clip_tension=cfg["contact"]["no_tension"],
        domain_lo=(-margin, -margin, -margin),
        domain_hi=(dom["length"] + margin, dom["width"] + margin, dom["height"] + margin),
        cutoffs=tuple(cutoffs),
        skin=skin,
        capacity_multiplier=nb["capacity_multiplier"],
        min_capacity=nb["min_capacity"],
        cell_list=cell_list,
        stride=stride,
        chunk_frames=cfg["chunk_frames"],
        precision=cfg["precision"],
        radius_max=(r_g, r_w),
    )
    theta = math.radians(cfg["slope_deg"])
    g = cfg["gravity"]
    water = None
    if nw:
        w = cfg["water"]
        water = WaterParams(eta_w=w["eta_w"], eta_g=w["eta_g"], s_E=w["s_E"], rho_w=w["rho_w"])
    dtype = precision.dtype(cfg["precision"])
    params = as_arrays(
        Params(
            dt=dt,
            gravity=np.array([g * math.sin(theta), 0.0, -g * math.cos(theta)]),
            contact=contact,
            water=water,
        ),
        dtype,
    )
    state = initial_state(system, centre, velocity, radius, mass, dtype)
    return Scene(
        name=name,
        text=text,
        config=cfg,
        overrides=overrides,
        system=system,
        params=params,
        state=state,
        kind=kind,
        n_frames=n_frames,
        limit=limit,
        warnings=tuple(
            _warnings(
                cfg, raw_contact, law, radius, kind, mass, v_scale, dt, terms, cfg["precision"]
            )
        ),
    )


def initial_state(system: System, centre, velocity, radius, mass, dtype) -> State:
    """State at rest in its initial contacts: zero history, lists allocated on the host."""
    import jax.numpy as jnp

    ng = system.n_gravel
    x = jnp.asarray(centre, dtype)
    fns = neighbors.neighbor_fns(system)
    nbrs = neighbors.allocate(fns, x, jnp.asarray(radius, dtype), system)
    slots = {
        "gg": (GRAVEL_GRAVEL, lambda: nbrs["gg"].idx.shape[1]),
        "gw": (GRAVEL_WALL, lambda: len(system.planes)),
        "gp": (GRAVEL_PILLAR, lambda: pillar_grids(system)["gp"].width),
    }
    suffixes = [s for s, term in (("", TANGENTIAL), (ROLL_SUFFIX, ROLLING)) if system.has(term)]
    history = {
        key + suffix: jnp.zeros((ng, width(), 3), dtype)
        for key, (term, width) in slots.items()
        if system.has(term)
        for suffix in suffixes
    }
    rotation = system.has(ROTATION)
    particles = Particles(
        radius=jnp.asarray(radius, dtype),
        mass=jnp.asarray(mass, dtype),
        inertia=jnp.asarray(0.4 * mass[:ng] * radius[:ng] ** 2, dtype),
    )
    zeros = jnp.zeros_like(x)
    return State(
        position=x,
        velocity=jnp.asarray(velocity, dtype),
        force=zeros,
        omega=jnp.zeros((ng, 3), dtype) if rotation else None,
        torque=jnp.zeros((ng, 3), dtype) if rotation else None,
        history=history,
        nbrs=nbrs,
        wall_force=jnp.zeros((len(system.planes), 3), dtype),
        pillar_force=jnp.zeros((len(system.pillars), 3), dtype),
        pressure=jnp.zeros((system.n_water,), dtype),
        step=jnp.asarray(0, jnp.int32),
        health=healthy(),
        particles=particles,
    )
