"""Measured stability limits against the estimate, and the cost of the health checks.

``python benchmarks/stability.py [--quick] [-o FILE.json] [--parts limits,health]``

Two parts (results in docs/PERFORMANCE.md, "Stability limit and health checks"; the scenes at
the edges of the model are ``extremes.py``):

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

``health``
    Step time of the seed scene with and without the in-scan health check
    (``jdem.integrate._health``; interleaved timed pairs and XLA's cost analysis), and
    the host-side energy check per frame.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

import numpy as np
from common import (
    BASE,
    CHUNK_FRAMES,
    command,
    machine,
    mini_scene,
    out_argument,
    write_results,
)

from jdem.scene_spec import PAIRS

VALUES = {
    "s_E": (1.0, 1e-2, 1e-4),
    "kn": (1e3, 1e4, 1e5),
    "eta_w": (0.0, 2e4, 2e5),
    "eta_g": (1.0, 100.0),
}
"""Grid values around :data:`BASE` (the seed scene's eta_w = 1.49, eta_g = 0.3 lie inside their
ranges)."""
CORNERS = (
    {"s_E": 1.0, "kn": 1e4, "eta_w": 0.0, "eta_g": 1.0},
    {"s_E": 1.0, "kn": 1e5, "eta_w": 2e4, "eta_g": 1.0},
    {"s_E": 1e-4, "kn": 1e4, "eta_w": 0.0, "eta_g": 1.0},
)
"""Combinations added to the one-at-a-time grid: stiff undamped water, stiff water and
gravel together, soft undamped water (largest overlaps)."""
EXTRA_CAPACITY = 12
"""Spare neighbour-list slots per row allocated before the bisection (fewer replays)."""
BLOWUP_FACTOR = 10.0
MAX_FACTOR = 256.0
"""The search stops this far above or below the estimate."""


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
        prog="python benchmarks/stability.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="coarser bisection (--tol 0.25), fewer health repeats",
    )
    out_argument(parser, "stability")
    parser.add_argument(
        "--parts",
        default="limits,health",
        help="comma-separated: limits, health",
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
        "command": command("stability", argv),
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
    if "health" in parts:
        out["health"] = measure_health(args.health_steps, 5 if args.quick else 15, log)
    metrics = {
        f"limits/{i}/ratio": row["ratio"]
        for i, row in enumerate(out.get("limits", []))
        if row["ratio"] is not None
    }
    if "health" in out:
        metrics["health/overhead_median_paired"] = out["health"]["health_overhead_median_paired"]
        metrics["health/step_us_with"] = out["health"]["step_us_with"]
    write_results(out, args.out, "stability", metrics)
    return 0


if __name__ == "__main__":
    sys.exit(main())
