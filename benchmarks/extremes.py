"""Scenes at the edges of the model: each runs or stops with a message.

Each scene runs through ``jdem.runner.run`` with ``dt = "auto"`` in float32 and float64: it
either runs or stops with a message; the message, the dt, the wall time and the energy drift
are recorded, and the float32 case is rerun at ``dt_safety = 1`` (dt = the estimate itself).

Example::

    python benchmarks/extremes.py --quick
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import command, machine, mini_scene, out_argument, write_results

from jdem.scaling import seed_scene
from jdem.scene_spec import PAIRS


def _mini(precision, duration, **changes):
    """The mini scene at rest with the seed scene's current water coefficients."""
    scene = mini_scene(precision, duration, water=seed_scene()["water"])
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
    seed = seed_scene()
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
    seed = seed_scene()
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
    seed = seed_scene()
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
        pair: {**seed_scene()["contact"][pair], "zeta_n": 0.0, "mu": 0.0} for pair in PAIRS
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


def main(argv=None) -> int:
    """Run every extreme scene; write the results file."""
    parser = argparse.ArgumentParser(
        prog="python benchmarks/extremes.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--quick", action="store_true", help="half the simulated times, float32 only"
    )
    out_argument(parser, "extremes")
    args = parser.parse_args(argv)
    precisions = ("float32",) if args.quick else ("float32", "float64")
    rows = run_extremes(args.quick, precisions, lambda msg: print(msg, flush=True))
    report = {"machine": machine(), "command": command("extremes", argv), "extremes": rows}
    metrics = {f"{r['case']}/{r['precision']}/wall_s": r["wall_s"] for r in rows if "wall_s" in r}
    write_results(report, args.out, "extremes", metrics)
    return 0


if __name__ == "__main__":
    sys.exit(main())
