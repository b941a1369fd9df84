"""Measured stability limits against the estimate, extreme scenes, cost of the health checks.

``jdem bench stability [--quick] [--out FILE.json] [--parts limits,extremes,health]``

Three parts (issue 4 §2; results in docs/PERFORMANCE.md, section "Stability"):

``limits``
    For a grid of the parameters that set the time step (E_w scale s_E, gravel k_n,
    eta_w, eta_g; one at a time around :data:`BASE`, see :func:`grid`) the real
    stability limit of a small dam-break scene (:func:`mini_scene`; ``--water-speed 1``
    launches its water column so that water-gravel drag acts) is found by
    bisection on dt and compared with the estimate ``scene.limit.dt`` (the critical
    step of jdem.stability before ``dt_safety``). The scene is compiled once per
    precision: dt, s_E, k_n, k_t, eta_w and eta_g are traced leaves of
    ``scene.params``, replaced with ``dataclasses.replace``; the output stride is
    fixed and the host loops over fixed-length chunks until the simulated time is
    reached. The estimate of each grid point comes from a fresh ``load_scene`` with
    the same overrides (cheap, nothing is run).

    A trial at one dt is *unstable* (the criterion) when, before the simulated time
    is reached, either the in-scan health record is set (a NaN/inf position or
    velocity, or a particle left the domain box), or the translational kinetic
    energy of a frame exceeds 10x ``jdem.runner.energy_budget`` (initial kinetic
    plus potential energy above the domain's lowest corner) -- the same two tests
    that stop ``jdem run``. Neighbour-list overflow is not a failure: the lists are
    allocated with spare capacity, and a chunk that still overflows is replayed on
    wider lists, as in the runner. The measured limit is the largest stable dt of a
    geometric bisection between a stable and an unstable dt (relative bracket
    ``--tol``). Bisection assumes that stability is monotone in dt; near the limit the
    outcome is chaotic (the same dt can pass or fail with a different chunking, which
    changes the summation order), so a measured limit is uncertain by about 20 %.

``extremes``
    Scenes at the edges of the model, each run through ``jdem.runner.run`` with
    ``dt = "auto"`` in float32 and float64: it either runs or stops with a message;
    the message, the dt, the wall time and the energy drift are recorded, and the float32
    case is rerun at ``dt_safety = 1`` (dt = the estimate itself).

``health``
    Step time of the seed scene with and without the in-scan health check
    (``jdem.integrate._health``; interleaved timed pairs and XLA's cost analysis), and
    the host-side energy check per frame.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import sys
import tempfile
import time
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from jdem.bench.common import machine
from jdem.scene_spec import PAIRS

BASE = {"s_E": 1e-2, "kn": 1e4, "eta_w": 2e4, "eta_g": 1.0}
"""Centre of the grid: the seed's values when issue 4 was written (the seed scene now uses
eta_w = 2e3, eta_g = 0.3; both lie inside the grid's range)."""
VALUES = {
    "s_E": (1.0, 1e-2, 1e-4),
    "kn": (1e3, 1e4, 1e5),
    "eta_w": (0.0, 2e4, 2e5),
    "eta_g": (1.0, 100.0),
}
"""Grid values of issue 4 §2."""
CORNERS = (
    {"s_E": 1.0, "kn": 1e4, "eta_w": 0.0, "eta_g": 1.0},
    {"s_E": 1.0, "kn": 1e5, "eta_w": 2e4, "eta_g": 1.0},
    {"s_E": 1e-4, "kn": 1e4, "eta_w": 0.0, "eta_g": 1.0},
)
"""Combinations added to the one-at-a-time grid: stiff undamped water, stiff water and
gravel together, soft undamped water (largest overlaps)."""
STRIDE = 20
"""Steps per frame of the bisection runs (static: fixed, dt varies)."""
CHUNK_FRAMES = 10
"""Frames per chunk; the last frames of a trial run one at a time, so a trial overshoots its
simulated time by less than STRIDE steps."""
EXTRA_CAPACITY = 12
"""Spare neighbour-list slots per row allocated before the bisection (fewer replays)."""
BLOWUP_FACTOR = 10.0
MAX_FACTOR = 256.0
"""The search stops this far above or below the estimate."""


def seed_dict() -> dict:
    text = resources.files("jdem.scenes").joinpath("sabo_dam_seed.toml").read_text()
    return tomllib.loads(text)


def mini_scene(
    precision: str = "float32",
    duration: float = 0.08,
    water_speed: float = 0.0,
    water: dict | None = None,
) -> dict:
    """A small dam break with the seed's gravel materials: 24 gravel, 98 water, 2 pillars.

    Flume 0.20 x 0.05 x 0.15 m, 2 pillars of 10 mm at 10 mm clear gaps (x = 0.11 m);
    a 3 x 3 x 3 lattice of 14/10/6 mm gravel (8 each, x = 0.045..0.10 m) directly upstream
    of them; a water column of 2 x 7 x 7 particles of 6 mm against the upstream wall
    (about 45 mm deep). Both lattices settle from t = 0 (drops of up to ~4 mm).

    With ``water_speed`` = 0 the jittered cubic water column collapses slowly and its front
    is still 25 mm short of the gravel at t = 0.08 s: the run exercises settling contacts
    (water on the bed, gravel on gravel) but no water-gravel drag. ``water_speed`` > 0 [m/s]
    launches the column downstream (a dam-break front arriving): it reaches the gravel
    at t ~ 0.03 s at 1 m/s, so drag and water impacts on gravel are exercised.
    ``water`` defaults to :data:`BASE` (eta_w, eta_g, s_E).
    """
    seed = seed_dict()
    gravel, block = copy.deepcopy(seed["particles"])
    gravel.update(counts=[8, 8, 8], region={"min": [0.045, 0.0, 0.0], "max": [0.0995, 0.05, 0.05]})
    block.update(
        count=98,
        region={"min": [0.0, 0.0, 0.0], "max": [0.0166, 0.05, 0.06]},
        velocity=[float(water_speed), 0.0, 0.0],
    )
    if water is None:
        water = {
            "eta_w": BASE["eta_w"],
            "eta_g": BASE["eta_g"],
            "s_E": BASE["s_E"],
            "rho_w": 1000.0,
        }
    scene = {
        k: v
        for k, v in seed.items()
        if k not in ("particles", "pillars", "domain", "observe", "output_interval")
    }
    scene.update(
        title="Mini sabo dam (stability bench)",
        precision=precision,
        duration=duration,
        dt_check=False,
        output_stride=STRIDE,
        chunk_frames=CHUNK_FRAMES,
        domain={
            "length": 0.20,
            "width": 0.05,
            "height": 0.15,
            "walls": ["bed", "left", "right", "upstream", "downstream"],
        },
        pillars=[{"diameter": 0.010, "x": 0.11, "count": 2, "gap": 0.010, "height": 0.08}],
        particles=[gravel, block],
        water=water,
        neighbor={"capacity_multiplier": 2.0},
    )
    return scene


def grid(full: bool = False) -> list[dict]:
    """Grid points: the base (seed) point, then one parameter varied at a time.

    The full factorial grid (3 x 3 x 3 x 2 = 54 points) is reduced to the 8 points of
    one-at-a-time variations around the seed's values plus the 3 :data:`CORNERS`;
    ``full`` gives all 54.
    """
    if full:
        import itertools

        keys = list(VALUES)
        combos = itertools.product(*VALUES.values())
        return [dict(zip(keys, combo, strict=True)) for combo in combos]
    points = [dict(BASE)]
    for key, values in VALUES.items():
        points += [{**BASE, key: v} for v in values if v != BASE[key]]
    return points + [dict(c) for c in CORNERS]


def overrides(point: dict) -> dict:
    out = {"water.s_E": point["s_E"], "water.eta_w": point["eta_w"], "water.eta_g": point["eta_g"]}
    out.update({f"contact.{pair}.kn": point["kn"] for pair in PAIRS})
    return out


def with_point(params, point: dict):
    """``params`` with the grid point's s_E, k_n (k_t = 2/7 k_n, the default), eta_w, eta_g."""
    import jax.numpy as jnp

    dtype = params.dt.dtype
    leaf = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    contact = {
        name: dataclasses.replace(cp, kn=leaf(point["kn"]), kt=leaf(2.0 / 7.0 * point["kn"]))
        for name, cp in params.contact.items()
    }
    water = dataclasses.replace(
        params.water, s_E=leaf(point["s_E"]), eta_w=leaf(point["eta_w"]), eta_g=leaf(point["eta_g"])
    )
    return dataclasses.replace(params, contact=contact, water=water)


def _same_params(a, b) -> bool:
    import jax

    la = jax.tree_util.tree_leaves(dataclasses.replace(a, dt=b.dt))
    lb = jax.tree_util.tree_leaves(b)
    return all(
        np.allclose(np.asarray(x), np.asarray(y), rtol=1e-6) for x, y in zip(la, lb, strict=True)
    )


def spare_capacity(state, system, extra=EXTRA_CAPACITY):
    """``state`` on neighbour lists with ``extra`` spare slots per row (history padded)."""
    from jdem import checked

    return checked.widen(state, system, 1, extra)


@dataclasses.dataclass
class Trial:
    dt: float
    stable: bool
    reason: str
    t_fail: float | None
    particle: int | None
    ke_max_ratio: float
    steps: int
    replays: int
    wall_s: float


def trial(system, state, params, dt, t_end, budget, mass) -> Trial:
    """Run from ``state`` with step ``dt`` until ``t_end`` in checked chunks (see module doc)."""
    import jax
    import jax.numpy as jnp

    from jdem import checked
    from jdem.integrate import compiled_rollout
    from jdem.runner import kinetic_energy
    from jdem.state import HEALTH_REASONS

    t0 = time.perf_counter()
    params = dataclasses.replace(params, dt=jnp.asarray(dt, params.dt.dtype))
    n_frames = math.ceil(t_end / dt / system.stride - 1e-9)
    done = replays = 0
    ke_max = 0.0
    while done < n_frames:
        count = CHUNK_FRAMES if n_frames - done >= CHUNK_FRAMES else 1
        roll = compiled_rollout(system, count)
        (new, frames), state, widened = checked.call(lambda s, r=roll: r(s, params), state, system)
        replays += widened
        health = np.asarray(new.health)
        ke = kinetic_energy(jax.tree_util.tree_map(np.asarray, frames), mass)
        finite = ke[np.isfinite(ke)]
        ke_max = max(ke_max, float(finite.max()) if len(finite) else math.inf)
        if health[0] >= 0:
            return Trial(
                dt,
                False,
                HEALTH_REASONS[int(health[2])],
                float(health[0]) * dt,
                int(health[1]),
                ke_max / budget,
                int(health[0]),
                replays,
                time.perf_counter() - t0,
            )
        bad = np.nonzero(ke > BLOWUP_FACTOR * budget)[0]
        if len(bad):
            step = int(np.asarray(frames.step)[bad[0]])
            return Trial(
                dt,
                False,
                f"kinetic energy > {BLOWUP_FACTOR:g}x budget",
                step * dt,
                None,
                ke_max / budget,
                step,
                replays,
                time.perf_counter() - t0,
            )
        state, done = new, done + count
    return Trial(
        dt,
        True,
        "",
        None,
        None,
        ke_max / budget,
        n_frames * system.stride,
        replays,
        time.perf_counter() - t0,
    )


def bisect(run, estimate, tol) -> tuple[float | None, float | None, list[Trial]]:
    """Largest stable and smallest unstable dt found, bracket hi/lo <= 1 + tol."""
    trials = []

    def stable(dt):
        t = run(dt)
        trials.append(t)
        return t.stable

    if stable(estimate):
        lo, hi = estimate, None
        while hi is None:
            nxt = lo * 2.0
            if nxt > MAX_FACTOR * estimate:
                return lo, None, trials
            if stable(nxt):
                lo = nxt
            else:
                hi = nxt
    else:
        lo, hi = None, estimate
        while lo is None:
            nxt = hi / 2.0
            if nxt < estimate / MAX_FACTOR:
                return None, hi, trials
            if stable(nxt):
                lo = nxt
            else:
                hi = nxt
    while hi / lo > 1.0 + tol:
        mid = math.sqrt(lo * hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo, hi, trials


def measure_limits(points, precision, duration, tol, log, water_speed=0.0) -> list[dict]:
    """Measured limit against the estimate for every grid point (one compile)."""
    from jdem.runner import energy_budget
    from jdem.scene import load_scene

    base = load_scene(mini_scene(precision, duration, water_speed))
    system = base.system
    state = spare_capacity(base.state, system)
    budget = energy_budget(base)
    mass = np.asarray(base.state.particles.mass)
    log(
        f"limits: {system.n_gravel} gravel + {system.n_water} water (speed {water_speed:g} m/s), "
        f"{precision}, "
        f"{duration:g} s simulated, energy budget {budget:.4g} J"
    )
    rows = []
    for point in points:
        fresh = load_scene(mini_scene(precision, duration, water_speed), overrides(point))
        assert fresh.system == system, "grid point changed the static System"
        params = with_point(base.params, point)
        assert _same_params(params, fresh.params), "params pytree differs from a fresh load"
        est = float(fresh.limit.dt)
        t0 = time.perf_counter()
        lo, hi, trials = bisect(
            lambda dt, p=params: trial(system, state, p, dt, duration, budget, mass), est, tol
        )
        fail = next((t for t in trials if not t.stable and t.dt == hi), None)
        row = {
            **point,
            "precision": precision,
            "water_speed": water_speed,
            "estimate_dt": est,
            "estimate_term": fresh.limit.term,
            "auto_dt": float(fresh.dt),
            "measured_dt": lo,
            "first_unstable_dt": hi,
            "ratio": None if lo is None else lo / est,
            "safe": lo is not None and lo >= est,
            "wasteful": lo is not None and lo > 10.0 * est,
            "failure": None if fail is None else {"reason": fail.reason, "t": fail.t_fail},
            "ke_max_ratio_at_limit": next((t.ke_max_ratio for t in trials if t.dt == lo), None),
            "trials": [dataclasses.asdict(t) for t in trials],
            "wall_s": time.perf_counter() - t0,
        }
        rows.append(row)
        ratio = "n/a" if lo is None else f"{lo / est:.3g}"
        measured = "none stable" if lo is None else f"{lo:.3g} s"
        unstable = "none" if hi is None else f"{hi:.3g}"
        log(
            f"  s_E={point['s_E']:g} kn={point['kn']:g} eta_w={point['eta_w']:g} "
            f"eta_g={point['eta_g']:g}: estimate {est:.3g} s ({fresh.limit.term}), measured "
            f"{measured} (unstable at {unstable}"
            f"{'' if fail is None else ': ' + fail.reason}), ratio {ratio}, "
            f"{len(trials)} trials, {row['wall_s']:.1f} s"
        )
    return rows


# ----------------------------------------------------------------------------- extremes


def _mini(precision, duration, **changes):
    """The mini scene at rest with the seed scene's current water coefficients."""
    scene = mini_scene(precision, duration, water=seed_dict()["water"])
    scene.pop("dt_check")
    scene.pop("output_stride")
    scene.update(changes)
    return scene


def _scaled_mini(precision, duration, factor):
    """The mini scene with every length times ``factor`` (1/6: 1 mm water particles)."""
    scene = _mini(precision, duration)
    for block in scene["particles"]:
        if "diameters" in block:
            block["diameters"] = [d * factor for d in block["diameters"]]
        else:
            block["diameter"] *= factor
        block["region"] = {k: [c * factor for c in v] for k, v in block["region"].items()}
    scene["domain"] = {
        **scene["domain"],
        **{k: scene["domain"][k] * factor for k in ("length", "width", "height")},
    }
    scene["pillars"] = [
        {**p, **{k: p[k] * factor for k in ("diameter", "x", "gap", "height")}}
        for p in scene["pillars"]
    ]
    return scene


def _impact(precision, kind):
    """One 14 mm gravel sphere (or a 6 mm water particle) at 10 m/s onto a pillar."""
    seed = seed_dict()
    d = 0.014 if kind == "gravel" else 0.006
    lo = [0.02, 0.015 - d / 2, 0.02]  # head-on: the centre at the pillar's y
    block = {
        "kind": kind,
        "diameter": d,
        "count": 1,
        "packing": "cubic",
        "density": 2650.0 if kind == "gravel" else 1000.0,
        "velocity": [10.0, 0.0, 0.0],
        "region": {"min": lo, "max": [c + 1.01 * d for c in lo]},
    }
    scene = {
        "title": f"10 m/s {kind} impact on a pillar",
        "precision": precision,
        "duration": 0.006,
        "output_interval": 0.0002,
        "gravity": 9.81,
        "domain": {
            "length": 0.2,
            "width": 0.03,
            "height": 0.1,
            "walls": ["bed", "left", "right", "upstream", "downstream"],
        },
        "pillars": [{"diameter": 0.010, "y": [0.015], "x": 0.06, "height": 0.08}],
        "particles": [block],
        "contact": seed["contact"],
        "water": seed["water"],
    }
    return scene


def _deep_column(precision, duration, depth_factor=10.0):
    """A closed 2 x 2 column of 6 mm water particles ``depth_factor`` x the seed's 60 mm."""
    seed = seed_dict()
    height = 0.0602 * depth_factor
    layers = math.floor((height - 2 * 0.00326) / 0.0066 + 1e-9) + 1
    block = {
        "kind": "water",
        "diameter": 0.006,
        "count": 4 * layers,
        "density": 1000.0,
        "packing": "cubic",
        "spacing": 1.1,
        "jitter": 0.04,
        "seed": 2,
        "region": {"min": [0.0, 0.0, 0.0], "max": [0.0139, 0.0139, height]},
    }
    return {
        "title": f"water column {depth_factor:g}x the seed's depth",
        "precision": precision,
        "duration": duration,
        "domain": {"length": 0.0139, "width": 0.0139, "height": height * 1.2},
        "particles": [block],
        "water": seed["water"],
    }


def _ratio_10(precision, duration):
    """60 mm and 6 mm gravel (radius ratio 10) with 6 mm water, pillars at 10 mm gaps."""
    seed = seed_dict()
    g = copy.deepcopy(seed["particles"][0])
    big = {
        **g,
        "diameters": [0.06],
        "counts": [2],
        "jitter": 0.0,
        "spacing": 1.02,
        "region": {"min": [0.10, 0.0, 0.0], "max": [0.2301, 0.08, 0.0625]},
    }
    small = {
        **g,
        "diameters": [0.006],
        "counts": [40],
        "seed": 3,
        "region": {"min": [0.10, 0.0, 0.065], "max": [0.23, 0.08, 0.09]},
    }
    water = {
        **seed["particles"][1],
        "count": 144,
        "region": {"min": [0.0, 0.0, 0.0], "max": [0.0233, 0.08, 0.06]},
    }
    return {
        "title": "radius ratio 1:10",
        "precision": precision,
        "duration": duration,
        "output_interval": duration / 10,
        "domain": {
            "length": 0.40,
            "width": 0.08,
            "height": 0.2,
            "walls": ["bed", "left", "right", "upstream", "downstream"],
        },
        "pillars": [{"diameter": 0.010, "x": 0.26, "count": 3, "gap": 0.010, "height": 0.1}],
        "particles": [big, small, water],
        "contact": seed["contact"],
        "water": seed["water"],
        "neighbor": {"capacity_multiplier": 2.0},
    }


def extreme_cases(quick: bool) -> list[tuple[str, str, object]]:
    """(name, what, builder(precision) -> scene name or dict + overrides)."""
    d = 0.5 if quick else 1.0
    zero = {"eta_w": 0.0, "eta_g": 0.0, "s_E": 0.01, "rho_w": 1000.0}
    undamped_contact = {
        pair: {**seed_dict()["contact"][pair], "zeta_n": 0.0, "mu": 0.0} for pair in PAIRS
    }
    return [
        (
            "seed s_E=1",
            "full seed scene (120 gravel, 450 water), water.s_E = 1",
            lambda p: (
                "sabo_dam_seed",
                {
                    "water.s_E": 1.0,
                    "duration": 0.02 * d,
                    "precision": p,
                    "output_interval": 0.002 * d,
                },
            ),
        ),
        (
            "1 mm particles",
            "mini scene scaled by 1/6: 1 mm water, 2.3/1.7/1 mm gravel",
            lambda p: (_scaled_mini(p, 0.02 * d, 1.0 / 6.0), {}),
        ),
        (
            "10 m/s gravel on pillar",
            "one 14 mm gravel sphere at 10 m/s onto a pillar",
            lambda p: (_impact(p, "gravel"), {}),
        ),
        (
            "10 m/s water on pillar",
            "one 6 mm water particle at 10 m/s onto a pillar",
            lambda p: (_impact(p, "water"), {}),
        ),
        (
            "deep column x10",
            "closed 2 x 2 water column 0.6 m deep (seed: 0.06 m)",
            lambda p: (_deep_column(p, 0.05 * d), {}),
        ),
        (
            "zero damping",
            "mini scene, eta_w = eta_g = 0, zeta_n = zeta_t = 0, mu = 0",
            lambda p: (
                _mini(p, 0.08 * d, water=zero, contact={"no_tension": True, **undamped_contact}),
                {},
            ),
        ),
        (
            "overdamped",
            "mini scene, eta_w = 2e6 N s/m^3, eta_g = 1e3",
            lambda p: (_mini(p, 0.002 * d, water={**zero, "eta_w": 2e6, "eta_g": 1e3}), {}),
        ),
        (
            "fcc dense start",
            "mini scene, both blocks fcc at spacing 1 (no jitter)",
            lambda p: (
                _mini(
                    p,
                    0.05 * d,
                    particles=[
                        {**b, "packing": "fcc", "spacing": 1.0, "jitter": 0.0}
                        for b in mini_scene()["particles"]
                    ],
                ),
                {},
            ),
        ),
        (
            "radius ratio 1:10",
            "60 mm + 6 mm gravel, 6 mm water, pillars at 10 mm gaps",
            lambda p: (_ratio_10(p, 0.05 * d), {}),
        ),
    ]


def energy_drift(frames: dict, mass, gravity, energy_released) -> dict:
    """Drift of translational kinetic + gravitational energy over the frames.

    Relative to the reference energy: initial kinetic energy plus the potential energy
    released by settling every particle onto the bed. Elastic energy stored in contacts
    and rotational energy are not counted (a stable run can dip below 0 by them, and
    dissipation makes ``final`` negative); a positive ``max_gain`` is energy created.
    """
    v, x = frames["velocity"], frames["position"]
    ke = 0.5 * np.sum(mass[None] * np.sum(v * v, -1), -1)
    pe = -np.sum(mass[None] * (x @ gravity), -1)
    total = ke + pe
    e0 = total[0]
    reference = max(float(ke[0]) + energy_released, 1e-30)
    return {
        "max_gain": float(np.max(total - e0) / reference),
        "final": float((total[-1] - e0) / reference),
        "min": float(np.min(total - e0) / reference),
        "reference_J": reference,
    }


def max_pillar_overlap(position, radius, pillars) -> float | None:
    """Largest overlap of a particle with a pillar over the frames, / its radius [-]."""
    if not pillars:
        return None
    worst = 0.0
    for pl in pillars:
        d = np.hypot(position[..., 0] - pl.x, position[..., 1] - pl.y)
        inside = (position[..., 2] >= pl.z0) & (position[..., 2] <= pl.z1)
        q = np.where(inside, (radius[None] + pl.radius - d) / radius[None], 0.0)
        worst = max(worst, float(q.max()))
    return worst


def _at_limit(scene_src, over, load_scene, run, error) -> dict:
    """The same scene at dt = the unscaled estimate (dt_safety = 1): is the estimate safe?"""
    t0 = time.perf_counter()
    scene = load_scene(scene_src, {**over, "dt_safety": 1.0})
    try:
        run(scene, None, progress=False, write_profiles=False)
        outcome, message = "runs", ""
    except error as err:
        outcome, message = "stops", str(err)
    return {
        "dt": scene.dt,
        "outcome": outcome,
        "message": message,
        "wall_s": time.perf_counter() - t0,
    }


def run_extremes(quick, precisions, log) -> list[dict]:
    from jdem import io
    from jdem.runner import SimulationError, run
    from jdem.scene import load_scene
    from jdem.schema import SceneError

    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="jdem-stability-"))
    for name, what, build in extreme_cases(quick):
        for precision in precisions:
            scene_src, over = build(precision)
            if isinstance(scene_src, dict):
                scene_src = {**scene_src, "precision": precision}
            row = {"case": name, "what": what, "precision": precision}
            t0 = time.perf_counter()
            try:
                scene = load_scene(scene_src, over)
            except SceneError as err:
                row.update(outcome="refused", message=str(err), wall_s=time.perf_counter() - t0)
                rows.append(row)
                log(f"  {name} [{precision}]: refused: {err}")
                continue
            row.update(
                n=scene.system.n,
                dt=scene.dt,
                limit_dt=float(scene.limit.dt),
                limit_term=scene.limit.term,
                duration=scene.config["duration"],
                steps=scene.n_frames * scene.system.stride,
            )
            path = tmp / f"{len(rows)}.h5"
            try:
                result, _ = run(scene, str(path), progress=False, write_profiles=False)
                row.update(
                    outcome="runs",
                    message="",
                    wall_s=time.perf_counter() - t0,
                    compile_s=result.compile_seconds,
                    replays=result.replays,
                )
            except SimulationError as err:
                row.update(outcome="stops", message=str(err), wall_s=time.perf_counter() - t0)
            frames = io.read_frames(str(path))
            mass = np.asarray(scene.state.particles.mass, float)
            g = np.asarray(scene.params.gravity, float)
            x0 = np.asarray(scene.state.position, float)
            radius = np.asarray(scene.state.particles.radius, float)
            released = float(
                np.sum(mass * ((x0 - (radius[:, None] * -g / np.linalg.norm(g))) @ -g))
            )  # potential above resting on the bed
            if len(frames.get("time", [])):
                fr = {
                    "velocity": np.concatenate(
                        [np.asarray(scene.state.velocity, float)[None], frames["velocity"]]
                    ),
                    "position": np.concatenate([x0[None], frames["position"]]),
                }
                row["energy"] = energy_drift(fr, mass, g, max(released, 0.0))
                p = frames.get("pressure")
                row["max_pressure_Pa"] = float(np.max(p)) if p is not None and p.size else None
                row["max_pillar_overlap"] = max_pillar_overlap(
                    frames["position"], radius, scene.system.pillars
                )
            if precision == "float32":
                row["at_limit"] = _at_limit(scene_src, over, load_scene, run, SimulationError)
            rows.append(row)
            extra = f", energy gain {row['energy']['max_gain']:.3g}" if "energy" in row else ""
            if "at_limit" in row:
                extra += f"; at dt = limit: {row['at_limit']['outcome']}"
            log(
                f"  {name} [{precision}]: {row['outcome']}, dt {row['dt']:.3g} s "
                f"({row['limit_term']}), {row['steps']} steps, {row['wall_s']:.1f} s{extra}"
                f"{'' if not row['message'] else ': ' + row['message']}"
            )
    return rows


# ----------------------------------------------------------------------------- health cost


def measure_health(steps, repeats, log) -> dict:
    """Step time of the seed scene with and without the in-scan health check."""
    import jax

    import jdem.integrate as integrate
    from jdem import neighbors, stability
    from jdem.runner import energy_budget, kinetic_energy
    from jdem.scene import load_scene

    scene = load_scene("sabo_dam_seed", {"output_stride": steps // 4, "duration": 1.0})
    state = spare_capacity(scene.state, scene.system)
    # A few hundred steps from the start; warm the lists on the host first.
    original = integrate._health
    timings = {"with": [], "without": []}
    fns = {}
    try:
        for variant in ("with", "without"):
            integrate.compiled_rollout.cache_clear()
            integrate._health = (
                original if variant == "with" else (lambda state, x, v, system: state.health)
            )
            fn = jax.jit(integrate.make_rollout(scene.system, 4))
            fns[variant] = fn.lower(state, scene.params).compile()
        for _ in range(repeats):
            for variant in ("with", "without"):
                t0 = time.perf_counter()
                new, frames = fns[variant](state, scene.params)
                jax.block_until_ready(new.position)
                timings[variant].append(time.perf_counter() - t0)
                if variant == "with":
                    assert not bool(neighbors.overflowed(new.nbrs))
    finally:
        integrate._health = original
        integrate.compiled_rollout.cache_clear()
    budget = energy_budget(scene)
    frames = jax.tree_util.tree_map(np.asarray, frames)
    host = []
    for _ in range(20):
        t0 = time.perf_counter()
        stability.energy_blowup(kinetic_energy(frames, scene.state.particles.mass), budget)
        host.append(time.perf_counter() - t0)
    n_steps = 4 * scene.system.stride
    w, wo = min(timings["with"]), min(timings["without"])
    paired = np.asarray(timings["with"]) / np.asarray(timings["without"])
    cost = {}
    for variant, exe in fns.items():
        try:
            c = exe.cost_analysis()
            c = c[0] if isinstance(c, list | tuple) else c
            cost[variant] = {k: float(c[k]) for k in ("flops", "bytes accessed") if k in c}
        except Exception:  # noqa: BLE001 (backend without cost analysis)
            cost[variant] = {}
    out = {
        "scene": "sabo_dam_seed",
        "n": scene.system.n,
        "steps": n_steps,
        "repeats": repeats,
        "step_us_with": 1e6 * w / n_steps,
        "step_us_without": 1e6 * wo / n_steps,
        "health_overhead_best": w / wo - 1.0,
        "health_overhead_median_paired": float(np.median(paired) - 1.0),
        "health_overhead_paired_iqr": [
            float(np.percentile(paired, 25) - 1),
            float(np.percentile(paired, 75) - 1),
        ],
        "xla_cost": cost,
        "host_energy_check_us_per_frame": 1e6 * min(host) / 4,
        "host_energy_check_vs_frame": min(host) / 4 / (w / 4),
        "timings_s": timings,
    }
    flops = ""
    if cost.get("with", {}).get("flops") and cost.get("without", {}).get("flops"):
        out["health_flops_fraction"] = cost["with"]["flops"] / cost["without"]["flops"] - 1.0
        flops = f", XLA flops +{100 * out['health_flops_fraction']:.2f} %"
    log(
        f"health: {out['step_us_with']:.1f} us/step with, {out['step_us_without']:.1f} without "
        f"(overhead {100 * out['health_overhead_best']:.1f} % best-of, "
        f"{100 * out['health_overhead_median_paired']:.1f} % median of {repeats} paired runs"
        f"{flops}); host energy check {out['host_energy_check_us_per_frame']:.1f} us per frame "
        f"({100 * out['host_energy_check_vs_frame']:.3f} % of a frame's steps)"
    )
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="jdem bench stability",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="coarser bisection (--tol 0.25), shorter extreme runs, float32 only",
    )
    parser.add_argument("--out", help="write the results as JSON here")
    parser.add_argument(
        "--parts",
        default="limits,extremes,health",
        help="comma-separated: limits, extremes, health",
    )
    parser.add_argument(
        "--precision",
        default="float32",
        choices=("float32", "float64"),
        help="precision of the limits grid",
    )
    parser.add_argument(
        "--full-grid",
        action="store_true",
        help="the full 54-point grid instead of one-at-a-time variations",
    )
    parser.add_argument("--points", help="only these grid point indices, e.g. 0,3")
    parser.add_argument(
        "--duration", type=float, default=0.08, help="simulated time of each bisection trial [s]"
    )
    parser.add_argument(
        "--water-speed",
        type=float,
        default=0.0,
        help="initial downstream speed of the water column [m/s] (0: settling "
        "only; 1: the front reaches the gravel at t ~ 0.03 s)",
    )
    parser.add_argument(
        "--tol",
        type=float,
        default=None,
        help="relative bracket of the bisection (default 0.1, quick 0.25)",
    )
    parser.add_argument("--health-steps", type=int, default=400)
    args = parser.parse_args(argv)
    parts = set(args.parts.split(","))
    tol = args.tol or (0.25 if args.quick else 0.1)

    def log(msg):
        print(msg, flush=True)

    out = {
        "command": "jdem bench stability " + " ".join(argv or sys.argv[1:]),
        "machine": machine(),
        "criterion": {
            "unstable": "in-scan health record set (NaN/inf or particle outside the domain box) "
            f"or translational kinetic energy > {BLOWUP_FACTOR:g}x energy_budget",
            "overflow": "replayed on wider lists (not a failure)",
            "tol": tol,
        },
    }
    if "limits" in parts:
        points = grid(args.full_grid)
        if args.points:
            points = [points[int(i)] for i in args.points.split(",")]
        out["limits"] = measure_limits(
            points, args.precision, args.duration, tol, log, args.water_speed
        )
    if "extremes" in parts:
        precisions = ("float32",) if args.quick else ("float32", "float64")
        out["extremes"] = run_extremes(args.quick, precisions, log)
    if "health" in parts:
        out["health"] = measure_health(args.health_steps, 5 if args.quick else 15, log)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1, default=float))
        log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
