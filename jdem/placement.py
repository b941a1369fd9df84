"""Where everything is at the start: walls, pillars and particle blocks, and the checks that the
particles fit (inside the walls, clear of the pillars and of each other). NumPy, host side."""

from __future__ import annotations

import math

import numpy as np

from jdem import packing
from jdem.materials import water_density
from jdem.schema import SceneError
from jdem.system import GRAVEL, WATER, Pillar, Plane

OVERLAP_TOLERANCE = 1e-3
"""Largest initial overlap accepted, as a fraction of the smallest radius [-]."""

MAX_PARTICLES = 1_000_000
"""Most particles a scene may hold; checked from the counts before anything is allocated."""

MAX_RANDOM = 20_000
"""Most particles of one ``packing = "random"`` block (random sequential addition is O(N^2))."""


def pillars(cfg) -> tuple[Pillar, ...]:
    """Every pillar of the ``[[pillars]]`` groups (rows of ``count`` centred across the width)."""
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
        if not 0.0 <= pc["x"] <= dom["length"]:
            raise SceneError(
                f"{path}.x = {pc['x']!r}: outside the flume length 0..{dom['length']} m"
            )
        if not 0.0 <= pc["z0"] < dom["height"]:
            raise SceneError(
                f"{path}.z0 = {pc['z0']!r}: the pillar foot must lie in the domain height "
                f"0 <= z0 < {dom['height']} m (the bed is z = 0)"
            )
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


def faces(cfg) -> tuple[Plane, ...]:
    """The six faces of the domain box, whether or not they are walls (normals inward)."""
    L, W, H = (cfg["domain"][k] for k in ("length", "width", "height"))
    table = {
        "bed": ((0, 0, 0), (0, 0, 1)),
        "top": ((0, 0, H), (0, 0, -1)),
        "left": ((0, 0, 0), (0, 1, 0)),
        "right": ((0, W, 0), (0, -1, 0)),
        "upstream": ((0, 0, 0), (1, 0, 0)),
        "downstream": ((L, 0, 0), (-1, 0, 0)),
    }
    return tuple(
        Plane(name, tuple(map(float, p)), tuple(map(float, u))) for name, (p, u) in table.items()
    )


def planes(cfg) -> tuple[Plane, ...]:
    """The walls named in ``domain.walls`` (normals into the domain)."""
    by_name = {pl.name: pl for pl in faces(cfg)}
    return tuple(by_name[n] for n in dict.fromkeys(cfg["domain"]["walls"]))


def block_count(block) -> int:
    """Particles a block asks for (0 when its sizes are incomplete: reported later)."""
    if block["diameters"] is not None and block["counts"] is not None:
        return sum(block["counts"])
    return block["count"] or 0


def check_counts(cfg):
    """SceneError for an empty scene or absurd counts, before anything is allocated."""
    if not cfg["particles"] and not cfg["logs"]:
        raise SceneError(
            "particles = [], logs = []: a scene needs at least one [[particles]] or [[logs]] block"
        )
    total = 0
    for i, block in enumerate(cfg["particles"]):
        n = block_count(block)
        if block["packing"] == "random" and n > MAX_RANDOM:
            raise SceneError(
                f"particles[{i}]: {n} particles with packing = 'random' (placed one by one, "
                f"O(N^2)): at most {MAX_RANDOM}; use packing = 'fcc' with a jitter"
            )
        total += n
    if total > MAX_PARTICLES:
        raise SceneError(
            f"particles: {total} particles in all, more than jdem's limit of {MAX_PARTICLES}; "
            f"reduce the counts"
        )


def block_diameters(block, path, rng) -> np.ndarray:
    """Diameters [m] of one ``[[particles]]`` block, unshuffled."""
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
    d = np.clip(d, dist["min"] or 0.0, dist["max"] or np.inf)
    if not np.all(np.isfinite(d) & (d > 0)):
        raise SceneError(
            f"{path}.distribution: sigma = {dist['sigma']!r} draws diameters of 0 or inf m; "
            f"give min and max, or a smaller sigma"
        )
    return d


def _fill(block, path, d, lo, hi, rng):
    try:
        if block["packing"] == "random":
            return packing.random_fill(d / 2, lo, hi, rng)
        if block["spacing"] * (1 - 2 * block["jitter"]) < 1:
            raise SceneError(
                f"{path}.jitter = {block['jitter']!r}: with spacing "
                f"{block['spacing']!r} neighbours could overlap; need "
                f"spacing * (1 - 2 jitter) >= 1"
            )
        return packing.lattice_fill(
            d / 2, lo, hi, block["packing"], block["spacing"], block["jitter"], rng
        )
    except packing.PackingError as err:
        raise SceneError(f"{path}.region = {block['region']}: the region {err}") from err


def place_blocks(cfg):
    """Radii [m], kinds, centres [m], velocities [m/s] and densities [kg/m^3], gravel first
    (empty arrays in a scene of logs alone)."""
    blocks = sorted(enumerate(cfg["particles"]), key=lambda ib: ib[1]["kind"] != "gravel")
    radius, kind, centre, velocity, density = [], [], [], [], []
    for i, block in blocks:
        path = f"particles[{i}]"
        rng = np.random.default_rng(block["seed"])
        d = block_diameters(block, path, rng)
        lo, hi = np.asarray(block["region"]["min"]), np.asarray(block["region"]["max"])
        if np.any(hi <= lo):
            raise SceneError(f"{path}.region: max {hi.tolist()} must exceed min {lo.tolist()}")
        rng.shuffle(d)
        x = _fill(block, path, d, lo, hi, rng)
        rho = block["density"] or (2650.0 if block["kind"] == "gravel" else water_density(cfg))
        radius.append(d / 2)
        kind.append(np.full(len(d), GRAVEL if block["kind"] == "gravel" else WATER))
        centre.append(x)
        velocity.append(np.broadcast_to(block["velocity"], x.shape))
        density.append(np.full(len(d), rho))
    if not blocks:  # a scene of logs alone
        return np.zeros(0), np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    cat = np.concatenate
    return cat(radius), cat(kind), cat(centre), cat(velocity), cat(density)


def _through(x, r, plane) -> tuple[int, float] | None:
    """(first particle whose sphere crosses ``plane``, its centre's gap [m]), or None."""
    gap = (x - np.asarray(plane.point)) @ np.asarray(plane.normal)
    bad = np.nonzero(~(gap >= r * (1 - OVERLAP_TOLERANCE)))[0]
    return (int(bad[0]), float(gap[bad[0]])) if len(bad) else None


def check_inside(x, r, planes, pillars, box=(), what="particle"):
    """SceneError naming the first particle (or ``what``) through a wall, out of the domain
    box (``box``: its six faces) or into a pillar."""
    walls = {pl.name for pl in planes}
    for pl in (*planes, *(f for f in box if f.name not in walls)):
        hit = _through(x, r, pl)
        if hit is not None:
            i, gap = hit
            where = f"the {pl.name!r} wall" if pl.name in walls else f"the open {pl.name} face"
            raise SceneError(
                f"{what} {i} at {np.round(x[i], 6).tolist()} (radius {r[i]:.4g} m) "
                f"is outside or through {where} of the domain (gap {gap:.4g} m); "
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


def check_overlaps(x, r):
    """SceneError naming the first pair of particles that overlap at the start."""
    hit = packing.first_overlap(x, r, OVERLAP_TOLERANCE)
    if hit:
        i, j, q = hit
        raise SceneError(
            f"particles {i} and {j} overlap by {q:.4g} m at start "
            f"(more than {OVERLAP_TOLERANCE:g} x the smallest radius); "
            f"check the particle blocks' regions and packing"
        )


AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
"""A ``[[logs]]`` block's ``axis`` choices other than "random": the log's direction."""

LOG_TRIES = 1000
"""Random draws per log before its block's region is declared too full."""

MAX_LOGS = 10_000
"""Most logs a scene may hold (placed one by one against all before them)."""

MAX_CHAIN = 1_000
"""Most spheres in one log's chain (length / (spacing x diameter))."""


def check_logs(cfg):
    """SceneError for a log shorter than thick, a chain of absurd length or too many logs,
    from the block fields alone, before anything is placed or allocated."""
    from jdem.rigid import chain_count

    total = 0
    for i, block in enumerate(cfg["logs"]):
        path, d, length = f"logs[{i}]", block["diameter"], block["length"]
        if length < d:
            raise SceneError(
                f"{path}.length = {length!r}: shorter than its diameter {d!r} m; a log is at "
                f"least as long as it is thick"
            )
        spheres = chain_count(d, length, block["spacing"]) if length / d < 1e9 else math.inf
        if spheres > MAX_CHAIN:
            raise SceneError(
                f"{path}: length {length!r} m over diameter {d!r} m at spacing "
                f"{block['spacing']!r} makes a chain of {spheres:.3g} spheres, more than "
                f"{MAX_CHAIN}; give a larger spacing or a shorter log"
            )
        total += block["count"]
    if total > MAX_LOGS:
        raise SceneError(f"logs: {total} logs in all, more than jdem's limit of {MAX_LOGS}")


def _log_quaternion(axis: str, rng) -> np.ndarray:
    """Unit quaternion taking the body axis 3 onto ``axis`` (a random direction for
    "random", the rest of the rotation random too)."""
    if axis == "random":
        q = rng.standard_normal(4)
        return q / np.linalg.norm(q)
    target = np.asarray(AXES[axis])
    turn = np.cross([0.0, 0.0, 1.0], target)
    if not np.any(turn):
        return np.array([1.0, 0.0, 0.0, 0.0])
    angle = np.arccos(np.clip(target[2], -1.0, 1.0))
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * turn / np.linalg.norm(turn)])


def _axis_of(q) -> np.ndarray:
    """Space-frame direction of body axis 3 for a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _clear(p, q, reach, others) -> bool:
    """Whether segment p-q keeps at least ``reach`` + the others' reach from every segment of
    ``others`` (list of (p, q, reach)); a point is a segment of zero length."""
    if not others:
        return True
    from jdem.geometry import segment_distance

    p2, q2, r2 = (np.asarray(a, float) for a in zip(*others, strict=True))
    d, _, _ = segment_distance(np.broadcast_to(p, p2.shape), np.broadcast_to(q, q2.shape), p2, q2)
    return bool(np.all(np.asarray(d) >= reach + r2))


def place_logs(cfg, centre, radius, pillars):
    """The logs of the ``[[logs]]`` blocks as host arrays (:func:`jdem.initial.initial_logs`),
    or None without logs.

    Each log is drawn at random (``seed``) inside its block's region with its direction
    (``axis``), its capsule (axis segment and radius) clear of the particles, the pillars and
    the logs placed before (:func:`jdem.geometry.segment_distance`). Mass and inertia are the
    solid cylinder's, the contact surface its chain of spheres (docs/MODEL.md §6b).
    """
    from jdem import rigid

    if not cfg["logs"]:
        return None
    check_logs(cfg)
    others = [(x, x, r) for x, r in zip(centre, radius, strict=True)]
    others += [((p.x, p.y, p.z0), (p.x, p.y, p.z1), p.radius) for p in pillars]
    logs = []
    for i, block in enumerate(cfg["logs"]):
        path = f"logs[{i}]"
        d, length = block["diameter"], block["length"]
        lo, hi = np.asarray(block["region"]["min"]), np.asarray(block["region"]["max"])
        if np.any(hi <= lo):
            raise SceneError(f"{path}.region: max {hi.tolist()} must exceed min {lo.tolist()}")
        rng = np.random.default_rng(block["seed"])
        offsets = rigid.chain_offsets(d, length, block["spacing"])
        mass, inertia = rigid.cylinder_inertia(d, length, block["density"])
        half = 0.5 * (length - d)
        for k in range(block["count"]):
            for _ in range(LOG_TRIES):
                q = _log_quaternion(block["axis"], rng)
                reach = np.abs(_axis_of(q)) * half + d / 2
                if np.any(hi - lo < 2 * reach):
                    raise SceneError(
                        f"{path}.region: {(hi - lo).tolist()} m is too small for a log of "
                        f"length {length!r} m and diameter {d!r} m along axis "
                        f"{block['axis']!r}"
                    )
                x = rng.uniform(lo + reach, hi - reach)
                ends = (x - half * _axis_of(q), x + half * _axis_of(q))
                if _clear(*ends, d / 2, others):
                    break
            else:
                raise SceneError(
                    f"{path}.region: no room for log {k} of {block['count']} clear of the "
                    f"particles, pillars and other logs after {LOG_TRIES} draws; give a larger "
                    f"region or fewer logs"
                )
            others.append((*ends, d / 2))
            logs.append((x, q, block["velocity"], mass, inertia, offsets, d / 2, block["water"]))
    spheres = max(len(log[5]) for log in logs)

    def padded(offsets):
        return np.concatenate([offsets, np.repeat(offsets[-1:], spheres - len(offsets), 0)])

    return {
        "position": np.stack([log[0] for log in logs]),
        "orientation": np.stack([log[1] for log in logs]),
        "velocity": np.asarray([log[2] for log in logs], float),
        "mass": np.asarray([log[3] for log in logs]),
        "inertia": np.stack([log[4] for log in logs]),
        "offsets": np.stack([padded(log[5]) for log in logs]),
        "radius": np.asarray([log[6] for log in logs]),
        "present": np.stack([np.arange(spheres) < len(log[5]) for log in logs]),
        "impermeable": np.asarray([log[7] == "impermeable" for log in logs]),
    }


def log_spheres_at(logs) -> np.ndarray:
    """Space-frame centres (n_logs x S, 3) [m] of the logs' chain spheres (host arrays)."""
    axis = np.stack([_axis_of(q) for q in logs["orientation"]])
    return (logs["position"][:, None] + logs["offsets"][..., 2:] * axis[:, None]).reshape(-1, 3)
