"""``jdem bench speed``: throughput, compile time and peak memory of jdem's time step.

For each scene (gravel-only, water-only, the seed's gravel + water), size N and
precision, a fresh Python process (so that peak memory and the float64 switch belong
to one case) builds the scaled seed geometry (:mod:`jdem.bench.scaled`), compiles the
rollout, runs it once (warm-up, which also sets the particles moving), then times
``--repeat`` further calls of the compiled rollout, each continuing from the last,
with ``jax.block_until_ready``. It checks that no particle went bad
(``final.health[0] == -1``) and that no neighbour list overflowed; on overflow it
widens the lists (as ``jdem.run`` does) and measures again.

Reported per case: particle-steps per second (N x steps / wall time of the best timed
call), compile time (trace + lower + XLA compile), the first call's time, peak
resident memory of the process (``getrusage`` maxrss), XLA's buffer sizes for the
compiled rollout and, on GPUs, the device's peak bytes in use. ``--profile`` also times
the pieces of a step (force evaluation, neighbour-list rebuild, no-rebuild check, and
the whole step made to rebuild, whose excess over the plain step is a rebuild's cost in a
run) and counts rebuilds. ``--lammps`` adds the side-by-side run of the same gravel-only
scene in LAMMPS (:mod:`jdem.bench.lammps`).

Examples::

    jdem bench speed --sizes 570,5000 --scenes gravel
    jdem bench speed --out bench_speed.json                       # full matrix
    jdem bench speed --scenes gravel --sizes 570,5000 --precisions float64 --lammps
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from jdem.bench.common import (
    compiled_memory,
    counted_steps,
    csv_list,
    device_peak_mb,
    machine,
    maxrss_mb,
    positive,
    run_case,
    worker,
)
from jdem.members import ENSEMBLE_DEVICES

SCENES = {"gravel": "gravel", "water": "water", "seed": "mixed", "mixed": "mixed"}
"""Scene names on the command line -> compositions of jdem.bench.scaled."""
DEFAULT_SIZES = (570, 5000, 50000)
PRECISIONS = ("float32", "float64")
WORK_PER_CALL = 1.0e6
"""Default particle-steps per timed call (sets --steps auto) [-]."""
FRAMES = 10
"""Frames per rollout call; steps per call = FRAMES x stride."""
MODULE = "jdem.bench.speed"
MAX_ATTEMPTS = 4
"""Neighbour-list widenings tried before a case is reported as overflowing."""


def auto_steps(n: int) -> int:
    """Steps per timed call: about WORK_PER_CALL particle-steps, 100..1000, x FRAMES."""
    steps = min(1000, max(100, round(WORK_PER_CALL / max(n, 1))))
    return FRAMES * max(1, round(steps / FRAMES))


# --------------------------------------------------------------------------- one case


def build(case: dict):
    """The case's Scene (scaled seed geometry)."""
    import jdem
    from jdem.bench.scaled import scaled_scene

    keys = ("skin", "capacity_multiplier", "min_capacity", "cell_list")
    neighbor = {k: case[k] for k in keys if case.get(k)}
    cfg = scaled_scene(
        case["n"],
        SCENES[case["scene"]],
        case["precision"],
        output_stride=case["steps"] // FRAMES,
        neighbor=neighbor,
    )
    if case.get("no_pillars"):
        cfg["pillars"] = []
    return jdem.load_scene(cfg), cfg


def widen(scene, state, extra: int):
    """``state`` on lists with ``extra`` more slots per row (0: doubled, as jdem.runner does)."""
    from jdem import checked

    return checked.widen(state, scene.system, 1 if extra else 2, extra)


def _check(final):
    import numpy as np

    from jdem import neighbors

    health = np.asarray(final.health)
    return bool(health[0] == -1), bool(neighbors.overflowed(final.nbrs)), health.tolist()


def kinetic_energy(state) -> float:
    """Translational kinetic energy 0.5 sum m v^2 [J] (LAMMPS's thermo ke)."""
    import numpy as np

    m = np.asarray(state.particles.mass, float)
    v = np.asarray(state.velocity, float)
    return float(0.5 * np.sum(m[:, None] * v * v))


def measure(case: dict) -> dict:
    """Build, compile, warm up and time one case (run inside a worker process)."""
    import jax

    import jdem
    from jdem import neighbors

    rss_start = maxrss_mb()
    load_start = list(os.getloadavg())
    t0 = time.perf_counter()
    scene, cfg = build(case)
    t_build = time.perf_counter() - t0
    system, params = scene.system, scene.params
    steps = FRAMES * system.stride
    start = scene.state
    caps0 = neighbors.capacities(start.nbrs)
    extra = case.get("extra_capacity")  # None: the scene's own allocation, doubled on overflow
    widened = extra is not None
    out = {
        **case,
        "n_gravel": system.n_gravel,
        "n_water": system.n_water,
        "dt": scene.dt,
        "steps": steps,
        "frames": FRAMES,
        "stride": system.stride,
        "skin_m": system.skin,
        "cell_list": system.cell_list,
        "pillars": len(system.pillars),
        "flume": [cfg["domain"]["length"], cfg["domain"]["width"]],
        "build_s": t_build,
        "backend": jax.default_backend(),
        "device": str(jax.local_devices()[0].device_kind),
        "attempts": 0,
        "initial_capacities": caps0,
    }
    for attempt in range(1, MAX_ATTEMPTS + 1):
        out["attempts"] = attempt
        state = widen(scene, start, extra or 0) if widened else start
        roll = jdem.compiled_rollout(system, FRAMES)
        t0 = time.perf_counter()
        compiled = roll.lower(state, params).compile()
        out["compile_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        final, _ = jax.block_until_ready(compiled(state, params))
        out["first_call_s"] = time.perf_counter() - t0
        ok, over, health = _check(final)
        out["ke_after_warm"] = kinetic_energy(final)
        times = []
        for _ in range(case["repeat"]):
            if over or not ok:
                break
            t0 = time.perf_counter()
            final, _ = jax.block_until_ready(compiled(final, params))
            times.append(time.perf_counter() - t0)
            ok, over, health = _check(final)
        out.update(
            capacities=neighbors.capacities(state.nbrs),
            healthy=ok,
            overflowed=over,
            health=health,
            extra_capacity=extra,
        )
        if not over:
            break
        start, widened, extra = widen(scene, start, extra or 0), False, None
    out["run_s"] = times
    if times:
        best = min(times)
        out["particle_steps_per_s"] = system.n * steps / best
        out["us_per_step"] = 1e6 * best / steps
        out["particle_steps_per_s_median"] = system.n * steps / sorted(times)[len(times) // 2]
    out["memory"] = compiled_memory(compiled)
    out["device_peak_mb"] = device_peak_mb()
    if case.get("profile") and times and ok and not over:
        out["pieces"] = profile_pieces(scene, final, params, case["profile_steps"])
    out["maxrss_mb"] = maxrss_mb()
    out["rss_start_mb"] = rss_start
    out["loadavg"] = [load_start[0], os.getloadavg()[0]]  # 1-min load at start and end
    return out


def _time(fn, *args, calls=5, budget_s=0.5):
    """Best wall time of one call of ``fn(*args)`` [s]: after a first (compiling) call, at
    least ``calls`` calls and as many more as fit in ``budget_s``. The first few calls after a
    compile run slow (a forced seed rebuild: 1.0-1.2 ms in the best of 2 calls, 0.69-0.80 ms
    in the best of 15, docs/PERFORMANCE.md T13)."""
    import jax

    jax.block_until_ready(fn(*args))  # compile + warm
    times = []
    while len(times) < calls or (sum(times) < budget_s and len(times) < 50):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return min(times)


def _first_index(nbrs, dtype):
    """A scalar that depends on the lists, to chain scanned rebuilds."""
    return nbrs[next(iter(nbrs))].idx[0, 0].astype(dtype)


def carried_forces(force_fn, params, k: int):
    """``run(state)``: k passes of ``force_fn`` on ``state``'s fixed lists, each pass's
    positions, angular velocities and contact history nudged by the last pass's forces,
    torques and new history, so that XLA can neither hoist the evaluation nor drop the torque
    and history work as dead code."""
    import jax

    def run(state):
        p = state.particles

        def body(carry, _):
            x, w, h = carry
            out = force_fn(x, state.velocity, w, h, state.nbrs, p, params)
            if out.torque is not None:
                w = w + 1e-30 * out.torque
            return (x + 1e-30 * out.force, w, {**h, **out.history}), None

        start = (state.position, state.omega, state.history)
        return jax.lax.scan(body, start, None, length=k)[0]

    return run


def profile_pieces(scene, state, params, k: int) -> dict:
    """Per-step cost of the pieces of a step, each scanned k times in one jit [s].

    force: the force function on fixed lists, its torques and history carried
    (:func:`carried_forces`); rebuild: a forced neighbour-list rebuild; check: the Verlet
    displacement check without a rebuild; step: the whole step (velocity Verlet,
    lists, history remap, forces, health); rebuilds: how many of the k steps rebuilt;
    rebuild_step: the whole step with its lists marked stale first, so that every step
    rebuilds (its excess over step is what a rebuild costs a run: the list search, the
    history remap and the branch).
    """
    import jax

    from jdem import neighbors, terms
    from jdem.forces import make_force_fn
    from jdem.integrate import make_step

    system = scene.system
    step = make_step(system)
    p = state.particles

    def term_forces(terms):
        """k force evaluations of the scene restricted to ``terms``, in one jit."""
        fn = make_force_fn(dataclasses.replace(system, terms=frozenset(terms)))
        return jax.jit(carried_forces(fn, params, k))

    forces = term_forces(system.terms)

    def list_updates(forced):
        """k neighbour updates in one jit: forced rebuilds, or the Verlet displacement check."""

        @jax.jit
        def run(state):
            def body(carry, _):
                x, nb = carry
                nb = neighbors.force_rebuild(nb) if forced else nb
                nb = neighbors.update(nb, x, p.radius, system)
                return (x + 1e-30 * _first_index(nb, x.dtype), nb), None

            return jax.lax.scan(body, (state.position, state.nbrs), None, length=k)[0]

        return run

    rebuild, check = list_updates(True), list_updates(False)

    def scanned_steps(forced):
        """k whole steps in one jit, and how many rebuilt; ``forced``: every one rebuilds."""
        run = counted_steps(step, k, forced)
        return jax.jit(lambda state: run(state, params))

    steps = scanned_steps(False)

    @jax.jit
    def remap(state):
        def body(h, _):
            idx = state.nbrs["gg"].idx
            return neighbors.remap_history(h, idx, idx, system.n_gravel), None

        return jax.lax.scan(body, state.history["gg"], None, length=k)[0]

    out = {"k": k}
    extras = terms.MODIFIERS & system.terms  # the gravel contact law's history and rotation
    groups = {
        t.name: {t.name} | (extras if t.law == "gravel-contact" else set())
        for t in terms.TERMS
        if t.partner is not None and system.has(t.name)
    }
    if len(groups) > 1:
        out["terms_s"] = {
            name: _time(term_forces(terms), state) / k for name, terms in groups.items()
        }
    if "gg" in state.history:
        out["remap_s"] = _time(remap, state) / k
    out["step_s"] = _time(steps, state) / k
    out["rebuilds"] = int(steps(state)[1])
    out["force_s"] = _time(forces, state) / k
    if state.nbrs:
        out["rebuild_s"] = _time(rebuild, state) / k
        out["check_s"] = _time(check, state) / k
        out["rebuild_step_s"] = _time(scanned_steps(True), state) / k
        with contextlib.suppress(Exception):
            cost = rebuild.lower(state).compile().cost_analysis()
            cost = cost[0] if isinstance(cost, list) else cost
            out["rebuild_bytes_accessed"] = cost.get("bytes accessed", 0.0)  # loop body: one pass
        out["cell_list_capacity"] = {
            name: cl.candidates.cell_list_capacity for name, cl in state.nbrs.items()
        }
    with contextlib.suppress(Exception):
        cost = forces.lower(state).compile().cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        out["force_flops"] = cost.get("flops", 0.0)  # XLA counts a loop body once
        out["force_bytes_accessed"] = cost.get("bytes accessed", 0.0)
    return out


# --------------------------------------------------------------------------- reporting


def _fmt(x, spec):
    return format(x, spec) if isinstance(x, int | float) else "-"


def table(results: list[dict]) -> str:
    """Plain-text table of the jdem cases."""
    head = (
        f"{'scene':7} {'N':>6} {'prec':7} {'cpus':>4} {'steps':>5} {'compile s':>9} "
        f"{'1st call s':>10} {'run s':>7} {'Mp-steps/s':>10} {'us/step':>8} "
        f"{'maxRSS MB':>9} {'XLA tmp MB':>10}  capacities / notes"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        note = r.get("error") or " ".join(
            f"{k}={c}/{p}" for k, (c, p) in r.get("capacities", {}).items()
        )
        if r.get("overflowed"):
            note += " OVERFLOW"
        if r.get("healthy") is False:
            note += f" UNHEALTHY {r.get('health')}"
        run = min(r["run_s"]) if r.get("run_s") else None
        rate = r.get("particle_steps_per_s")
        if r.get("no_pillars"):
            note += " no-pillars"
        lines.append(
            f"{r['scene']:7} {r['n']:>6} {r['precision']:7} {r.get('cpus') or 'all':>4} "
            f"{r.get('steps', 0):>5} {_fmt(r.get('compile_s'), '9.2f')} "
            f"{_fmt(r.get('first_call_s'), '10.2f')} {_fmt(run, '7.3f')} "
            f"{_fmt(rate / 1e6 if rate else None, '10.3f')} {_fmt(r.get('us_per_step'), '8.0f')} "
            f"{_fmt(r.get('maxrss_mb'), '9.0f')} "
            f"{_fmt(r.get('memory', {}).get('temp_mb'), '10.1f')}  {note}"
        )
    return "\n".join(lines)


def profile_table(results: list[dict]) -> str:
    """Per-step cost of the pieces of a step [us] (--profile)."""
    rows = [r for r in results if r.get("pieces")]
    if not rows:
        return ""
    head = (
        f"{'scene':7} {'N':>6} {'prec':7} {'step':>7} {'forces':>7} {'rebuild':>8} "
        f"{'check':>6} {'remap':>7} {'rebuilds':>8} {'rebuilding step':>15} "
        f"{'rebuild/step':>12}  forces by term [us]"
    )
    lines = [
        "per-step cost of the pieces [us]; rebuild/step: (rebuilding step - step) / step",
        head,
        "-" * len(head),
    ]

    def us(p, key):
        return _fmt(1e6 * p[key] if key in p else None, "7.0f")

    for r in rows:
        p = r["pieces"]
        terms = " ".join(f"{k}={1e6 * v:.0f}" for k, v in p.get("terms_s", {}).items())
        ratio = None
        if "rebuild_step_s" in p:
            ratio = (p["rebuild_step_s"] - p["step_s"]) / p["step_s"]
        lines.append(
            f"{r['scene']:7} {r['n']:>6} {r['precision']:7} {us(p, 'step_s')} "
            f"{us(p, 'force_s')} {us(p, 'rebuild_s'):>8} {us(p, 'check_s'):>6} "
            f"{us(p, 'remap_s')} {p['rebuilds']:>4}/{p['k']:<3} "
            f"{us(p, 'rebuild_step_s'):>15} {_fmt(ratio, '12.1f')}  {terms}"
        )
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jdem bench speed",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scenes",
        type=csv_list(str),
        default=["gravel", "water", "seed"],
        help="comma list of gravel, water, seed (= mixed) [default: all three]",
    )
    p.add_argument(
        "--sizes",
        type=csv_list(positive(int)),
        default=list(DEFAULT_SIZES),
        help="comma list of particle counts N [default: 570,5000,50000]",
    )
    p.add_argument(
        "--precisions",
        type=csv_list(str),
        default=list(PRECISIONS),
        help="comma list of float32, float64 [default: both]",
    )
    p.add_argument(
        "--steps",
        default="auto",
        help=f"steps per timed call, a multiple of {FRAMES}, or auto "
        f"(~{WORK_PER_CALL:.0e} particle-steps, 100..1000)",
    )
    p.add_argument(
        "--repeat", type=positive(int), default=2, help="timed calls per case (best is kept)"
    )
    p.add_argument("--skin", type=float, help="neighbour skin [m] (default: the scene's)")
    p.add_argument("--capacity-multiplier", type=float, help="neighbour capacity factor")
    p.add_argument(
        "--min-capacity",
        type=int,
        help="smallest neighbour-row width; the flat pair lists get a quarter of it per row "
        "(default: the scene's, 12)",
    )
    p.add_argument("--cell-list", choices=("auto", "on", "off"), help="neighbour cell lists")
    p.add_argument(
        "--extra-capacity",
        type=int,
        help="extra candidate and pair slots per row from the start (default: none, "
        "the scene's allocation; doubled on overflow as jdem run does)",
    )
    p.add_argument(
        "--no-pillars",
        action="store_true",
        help="drop the dam pillars (isolates particle-particle and wall costs)",
    )
    p.add_argument("--cpus", type=int, default=0, help="pin each worker to this many cores")
    p.add_argument(
        "--profile",
        action="store_true",
        help="also time force evaluation, list rebuild, check and a step that rebuilds, per step",
    )
    p.add_argument(
        "--profile-steps", type=positive(int), default=50, help="steps per profiled piece"
    )
    p.add_argument("--timeout", type=positive(float), default=290.0, help="seconds per case")
    p.add_argument("--out", default="bench_speed.json", help="JSON results file")
    p.add_argument(
        "--lammps",
        action="store_true",
        help="also run the gravel scene in LAMMPS and report jdem/LAMMPS",
    )
    p.add_argument("--lammps-sizes", type=csv_list(int), default=[570, 5000])
    p.add_argument("--lammps-np", type=csv_list(int), default=[1, 2], help="MPI ranks to try")
    p.add_argument(
        "--lammps-style",
        choices=("granular", "hooke"),
        default="hooke",
        help="pair granular (exact damping map) or gran/hooke/history (classic)",
    )
    p.add_argument("--lammps-repeat", type=positive(int), default=3)
    p.add_argument(
        "--lammps-jdem-cpus",
        type=csv_list(int),
        default=[0],
        help="jdem worker pinnings for the comparison (0 = all cores; e.g. 0,1)",
    )
    p.add_argument(
        "--ensemble",
        type=positive(int),
        metavar="K",
        help="time K members spread over --devices CPU devices and as one vmapped batch on "
        "one, against one member (jdem.bench.ensemble), instead of the single-run cases",
    )
    p.add_argument(
        "--devices",
        type=positive(int),
        default=ENSEMBLE_DEVICES,
        help=f"--ensemble: CPU devices of the ensemble's process (default {ENSEMBLE_DEVICES})",
    )
    p.add_argument(
        "--ensemble-mode",
        choices=("packings", "params"),
        default="packings",
        help="members differ by packing, or share one and differ by water coefficients",
    )
    p.add_argument("--worker", help=argparse.SUPPRESS)
    return p


def cases_from(args) -> list[dict]:
    unknown = [s for s in args.scenes if s not in SCENES]
    if unknown:
        raise SystemExit(
            f"jdem bench speed: unknown scene(s) {unknown}; choose from {list(SCENES)}"
        )
    bad = [p for p in args.precisions if p not in PRECISIONS]
    if bad:
        raise SystemExit(f"jdem bench speed: unknown precision(s) {bad}")
    out = []
    for scene in args.scenes:
        for n in args.sizes:
            for prec in args.precisions:
                out.append(case_for(args, scene, n, prec))
    return out


def case_for(args, scene, n, precision, cpus=None) -> dict:
    steps = auto_steps(n) if args.steps == "auto" else int(args.steps)
    if steps % FRAMES:
        raise SystemExit(f"jdem bench speed: --steps {steps} is not a multiple of {FRAMES}")
    return {
        "scene": scene,
        "n": n,
        "precision": precision,
        "steps": steps,
        "repeat": args.repeat,
        "skin": args.skin,
        "capacity_multiplier": args.capacity_multiplier,
        "min_capacity": args.min_capacity,
        "cell_list": args.cell_list,
        "extra_capacity": args.extra_capacity,
        "no_pillars": args.no_pillars,
        "cpus": args.cpus if cpus is None else cpus,
        "profile": args.profile,
        "profile_steps": args.profile_steps,
        "ensemble": args.ensemble,
        "ensemble_mode": args.ensemble_mode,
    }


def run_jdem(case: dict, timeout: float) -> dict:
    """:func:`measure` of ``case`` in a fresh worker process."""
    return run_case(case, timeout, MODULE)


def main(argv=None) -> int:
    """Entry point of ``jdem bench speed``; returns the exit status."""
    args = parser().parse_args(argv)
    if args.worker:
        return worker(args.worker, measure)
    info = machine()
    print(
        f"jdem bench speed on {info['cpu_model']} ({info['nproc']} cores, load "
        f"{info['loadavg']}), jax {info.get('jax')}",
        flush=True,
    )
    if args.ensemble is not None:
        return _ensembles(args, argv, info)
    results = []
    for case in cases_from(args):
        print(f"  {case['scene']} N={case['n']} {case['precision']} ...", end=" ", flush=True)
        r = run_case(case, args.timeout, MODULE)
        results.append(r)
        rate = r.get("particle_steps_per_s")
        print(
            r.get("error") or f"{rate / 1e6:.3f} M particle-steps/s"
            if rate
            else r.get("error", "no timing"),
            flush=True,
        )
    report = {
        "machine": info,
        "command": "jdem bench speed " + " ".join(argv or sys.argv[1:]),
        "results": results,
    }
    text = table(results)
    if args.profile:
        text += "\n\n" + profile_table(results)
    if args.lammps:
        from jdem.bench import lammps

        comparison = lammps.compare(args, results, run_jdem, case_for, build)
        report["lammps"] = comparison
        text += "\n\n" + lammps.table(comparison)
    report["machine_end"] = {"loadavg": list(os.getloadavg())}
    Path(args.out).write_text(json.dumps(report, indent=1))
    print()
    print(text)
    print(f"\nwritten {args.out}")
    failed = [
        r for r in results if r.get("error") or r.get("overflowed") or r.get("healthy") is False
    ]
    return 1 if failed else 0


def _ensembles(args, argv, info) -> int:
    """``--ensemble K``: every case as K members against one (:mod:`jdem.bench.ensemble`)."""
    from jdem.bench import ensemble

    results = []
    for case in cases_from(args):
        print(
            f"  {case['scene']} N={case['n']} {case['precision']} K={args.ensemble} ...",
            end=" ",
            flush=True,
        )
        module = "jdem.bench.ensemble"
        alone_case = {**case, "single_only": True, "devices": 1}
        alone = [run_case(alone_case, args.timeout, module)]
        r = run_case({**case, "devices": args.devices}, args.timeout, module)
        if r.get("backend") == "cpu" and r.get("devices", 1) > 1:  # a second one after it
            alone.append(run_case(alone_case, args.timeout, module))
        failed = [x for x in [r] + alone if "error" in x]
        if failed:
            r = failed[0]
        else:
            r["single_alone"] = alone
            r["gains"] = ensemble.gains(r, alone)
        results.append(r)
        print(
            r.get("error") or f"per-member gain {r['gains']['spread']['single_alone']:.2f}",
            flush=True,
        )
    report = {
        "machine": info,
        "command": "jdem bench speed " + " ".join(argv or sys.argv[1:]),
        "ensembles": results,
        "machine_end": {"loadavg": list(os.getloadavg())},
    }
    Path(args.out).write_text(json.dumps(report, indent=1))
    print()
    print(ensemble.table(results))
    print(f"\nwritten {args.out}")
    return 1 if any(r.get("error") for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
