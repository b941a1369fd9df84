"""Throughput, compile time and peak memory of jdem's time step.

For each scene (gravel-only, water-only, the seed's gravel + water), size N and
precision, a fresh Python process (so that peak memory and the float64 switch belong
to one case) builds the scaled seed geometry (:func:`jdem.scaling.scaled_scene`), compiles
the rollout, runs it once (warm-up, which also sets the particles moving), then times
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
run) and counts rebuilds.

``--files`` times scene files instead (shipped names or paths; ``NAME:no-logs`` is the scene
without its ``[[logs]]`` blocks), all in one worker process, in turns: each is compiled,
advanced ``--warm`` simulated seconds (overflows widened and replayed), then timed in
``--repeat`` rounds of one ``--steps``-step call per scene, each continuing from the last, so
that every scene sees the same machine load. Reported: microseconds per step (best and median
call) and the ratio to the first scene.

Examples::

    python benchmarks/speed.py --files sabo_dam_driftwood,sabo_dam_driftwood:no-logs,sabo_dam_seed
    python benchmarks/speed.py --sizes 570,5000 --scenes gravel
    python benchmarks/speed.py                                   # full matrix
    python benchmarks/speed.py --scenes seed --sizes 570 --precisions float32 --profile
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
import time
from pathlib import Path

from common import (
    FRAMES,
    build,
    case_arguments,
    case_name,
    cases_from,
    command,
    compiled_memory,
    counted_steps,
    csv_list,
    device_peak_mb,
    machine,
    maxrss_mb,
    out_argument,
    positive,
    run_case,
    worker,
    write_results,
)

SCRIPT = Path(__file__).resolve()
MAX_ATTEMPTS = 4
"""Neighbour-list widenings tried before a case is reported as overflowing."""


# --------------------------------------------------------------------------- one case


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


# --------------------------------------------------------------------------- scene files


def scene_file(name: str) -> dict:
    """The scene dict of a shipped scene or a scene file; ``NAME:no-logs`` without its logs."""
    import tomllib

    from jdem.scene import read_scene_text

    base, _, variant = name.partition(":")
    if variant not in ("", "no-logs"):
        raise SystemExit(f"--files {name!r}: the only variant is NAME:no-logs")
    cfg = tomllib.loads(read_scene_text(base)[1])
    if variant:
        cfg.pop("logs", None)
    return cfg


def measure_files(case: dict) -> dict:
    """Compile, warm up and time the scene files of ``case["files"]`` in turns, one process."""
    import jax
    import numpy as np

    import jdem
    from jdem import checked

    runs = []
    for name in case["files"]:
        cfg = {**scene_file(name), "output_stride": case["steps"]}
        cfg.pop("output_interval", None)
        scene = jdem.load_scene(cfg)
        roll = jdem.compiled_rollout(scene.system, 1)
        warm = max(1, round(case["warm"] / (scene.dt * case["steps"])))
        state, t0 = scene.state, time.perf_counter()
        for _ in range(warm):
            (state, _), _, _ = checked.call(
                lambda s, sc=scene, r=roll: r(s, sc.params), state, scene.system
            )
        runs.append(
            {
                "scene": name, "n_gravel": scene.system.n_gravel, "n_water": scene.system.n_water,
                "n_logs": scene.system.n_logs, "dt": scene.dt, "steps": case["steps"],
                "warm_s": time.perf_counter() - t0, "warm_sim_s": warm * case["steps"] * scene.dt,
                "times": [], "roll": roll, "params": scene.params, "state": state,
                "system": scene.system,
            }
        )  # fmt: skip
    for _ in range(case["repeat"]):
        for r in runs:
            t0 = time.perf_counter()
            final, _ = jax.block_until_ready(r["roll"](r["state"], r["params"]))
            r["times"].append(time.perf_counter() - t0)
            if checked.overflowed(final):  # widen for the next round; this call is dropped
                r["times"].pop()
                final = checked.widen(r["state"], r["system"])
            r["state"] = final
    out = []
    for r in runs:
        times = sorted(r.pop("times"))
        for key in ("roll", "params", "state", "system"):
            r.pop(key)
        r["healthy"] = True
        if times:
            r["us_per_step"] = 1e6 * times[0] / r["steps"]
            r["us_per_step_median"] = 1e6 * times[len(times) // 2] / r["steps"]
            r["calls"] = len(times)
        out.append(r)
    base = out[0].get("us_per_step")
    for r in out:
        if base and r.get("us_per_step"):
            r["ratio"] = float(np.round(r["us_per_step"] / base, 4))
    return {**case, "runs": out, "backend": jax.default_backend()}


def files_table(result: dict) -> str:
    """Plain-text table of the --files runs."""
    head = (
        f"{'scene':32} {'gravel':>6} {'water':>6} {'logs':>4} {'dt s':>9} {'warm sim s':>10} "
        f"{'us/step':>8} {'median':>8} {'ratio':>6}"
    )
    lines = [head, "-" * len(head)]
    for r in result.get("runs", []):
        lines.append(
            f"{r['scene']:32} {r['n_gravel']:>6} {r['n_water']:>6} {r['n_logs']:>4} "
            f"{r['dt']:>9.3g} {r['warm_sim_s']:>10.3f} {_fmt(r.get('us_per_step'), '8.0f')} "
            f"{_fmt(r.get('us_per_step_median'), '8.0f')} {_fmt(r.get('ratio'), '6.2f')}"
        )
    return "\n".join(lines)


def main_files(args, argv) -> int:
    """``--files``: one worker process times every scene file (:func:`measure_files`)."""
    steps = 200 if args.steps == "auto" else int(args.steps)
    case = {"files": args.files, "steps": steps, "repeat": args.repeat, "warm": args.warm}
    case["cpus"] = args.cpus
    result = run_case(case, args.timeout, SCRIPT)
    print(result.get("error") or files_table(result))
    metrics = {
        f"{r['scene']}/us_per_step": r["us_per_step"]
        for r in result.get("runs", [])
        if "us_per_step" in r
    }
    report = {"machine": machine(), "command": command("speed", argv), "results": [result]}
    write_results(report, args.out, "speed", metrics)
    return 1 if result.get("error") else 0


def _time(fn, *args, calls=5, budget_s=0.5):
    """Best wall time of one call of ``fn(*args)`` [s]: after a first (compiling) call, at
    least ``calls`` calls and as many more as fit in ``budget_s``. The first few calls after a
    compile run slow (a forced seed rebuild: 1.0-1.2 ms in the best of 2 calls, 0.69-0.80 ms
    in the best of 15)."""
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
            out = force_fn(x, state.velocity, w, h, state.nbrs, p, params, logs=state.logs)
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
                nb = neighbors.update(nb, x, r, system)
                return (x + 1e-30 * _first_index(nb, x.dtype), nb), None

            x, r = neighbors.with_log_spheres(state.position, p.radius, state.logs, system)
            return jax.lax.scan(body, (x, state.nbrs), None, length=k)[0]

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
        prog="python benchmarks/speed.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    case_arguments(p)
    p.add_argument(
        "--extra-capacity",
        type=int,
        help="extra candidate and pair slots per row from the start (default: none, "
        "the scene's allocation; doubled on overflow as jdem run does)",
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="also time force evaluation, list rebuild, check and a step that rebuilds, per step",
    )
    p.add_argument(
        "--profile-steps", type=positive(int), default=50, help="steps per profiled piece"
    )
    p.add_argument(
        "--files",
        type=csv_list(str),
        help="time these scene files (shipped names or paths; NAME:no-logs drops the logs) "
        "in one process, in turns, instead of the scaled scenes; --steps per call (auto: 200)",
    )
    p.add_argument(
        "--warm",
        type=float,
        default=0.05,
        help="with --files: simulated seconds each scene runs before it is timed [default 0.05]",
    )
    p.add_argument("--worker", help=argparse.SUPPRESS)
    out_argument(p, "speed")
    return p


def metrics(results: list[dict]) -> dict:
    """Headline numbers per case: particle-steps per second, compile time, peak memory."""
    out = {}
    for r in results:
        name = case_name(r)
        for key in ("particle_steps_per_s", "compile_s", "maxrss_mb"):
            if isinstance(r.get(key), int | float):
                out[f"{name}/{key}"] = r[key]
        for key, value in r.get("pieces", {}).items():
            if key.endswith("_s") and isinstance(value, int | float):
                out[f"{name}/profile/{key}"] = value
    return out


def main(argv=None) -> int:
    """Time every case in its own worker process; write the results file; 1 if one failed."""
    args = parser().parse_args(argv)
    if args.worker:
        return worker(
            args.worker, lambda case: (measure_files if "files" in case else measure)(case)
        )
    if args.files:
        return main_files(args, argv)
    info = machine()
    print(
        f"speed on {info['cpu_model']} ({info['nproc']} cores, load "
        f"{info['loadavg']}), jax {info.get('jax')}",
        flush=True,
    )
    results = []
    for case in cases_from(args):
        case.update(
            extra_capacity=args.extra_capacity,
            profile=args.profile,
            profile_steps=args.profile_steps,
        )
        print(f"  {case_name(case)} ...", end=" ", flush=True)
        r = run_case(case, args.timeout, SCRIPT)
        results.append(r)
        rate = r.get("particle_steps_per_s")
        print(f"{rate / 1e6:.3f} M particle-steps/s" if rate else r.get("error"), flush=True)
    text = table(results)
    if args.profile:
        text += "\n\n" + profile_table(results)
    print()
    print(text)
    report = {
        "machine": info,
        "command": command("speed", argv),
        "results": results,
    }
    write_results(report, args.out, "speed", metrics(results))
    failed = [
        r for r in results if r.get("error") or r.get("overflowed") or r.get("healthy") is False
    ]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
