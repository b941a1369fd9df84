"""K ensemble members spread over devices, as one batch on one device, and member 0 alone.

The members are a scaled seed scene (:func:`jdem.scaling.scaled_scene`) with K different
packings (the lattice jitter seed of every particle block is 1 + k, ...), or with
``--mode params`` one packing and K parameter sets (s_E, eta_w, eta_g scaled by
0.8 ... 1.25: a CMA-ES population, ``batch_params=True``). They are stacked with
:func:`jdem.checked.stack` and run by :func:`jdem.integrate.compiled_ensemble_rollout`, spread
over the worker's devices (``--devices`` CPU devices: :mod:`jdem.members`) and on its first
device only; the single run is member 0 alone (:func:`jdem.compiled_rollout`) on the same row
widths.

After one warm-up call of each (which also sets the particles moving), the :data:`PROGRAMS`
alternate ``repeat`` times, each continuing from its previous state, so that all see the same
machine load; every call records wall and process CPU time and the load. Member 0 alone is also
timed in a one-device process before the ensemble's (and after it, on a CPU with several
devices), because in a many-device process a single run is slower (up to 1.7 x).
Reported: per-member throughput (K N steps / ensemble time) against the single run's
(N steps / single time), and the rebuild rate of each (rebuilds per 1000 steps, counted in a
separate scanned copy of the step; the members of one batch rebuild together).

Example::

    python benchmarks/ensemble.py --members 8 --devices 2 --scenes seed --sizes 570
"""

from __future__ import annotations

import argparse
import copy
import statistics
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
    loadavg,
    machine,
    maxrss_mb,
    out_argument,
    positive,
    run_case,
    worker,
    write_results,
)

from jdem.members import ENSEMBLE_DEVICES

SCRIPT = Path(__file__).resolve()
PARAM_SCALES = (1.0, 0.8, 1.25, 0.9, 1.1, 0.85, 1.18, 0.95)
"""Multipliers of the water coefficients of the members in ``params`` mode (cycled)."""


def member_configs(cfg: dict, k: int) -> list[dict]:
    """K copies of a scene dict with different packings (jitter seeds 1 + member, ...)."""
    out = []
    for member in range(k):
        c = copy.deepcopy(cfg)
        for b, block in enumerate(c["particles"]):
            block["seed"] = 1 + member + 1000 * b
        out.append(c)
    return out


def member_params(params, k: int):
    """K parameter sets (leading axis): the water coefficients scaled per member."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    sets = []
    for member in range(k):
        s = PARAM_SCALES[member % len(PARAM_SCALES)]
        water = params.water
        if water is not None:
            water = dataclasses.replace(
                water, eta_w=water.eta_w * s, eta_g=water.eta_g / s, s_E=water.s_E * s
            )
        sets.append(dataclasses.replace(params, water=water))
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *sets)


def _rebuild_counter(system, k_steps: int, axis_name=None):
    """``(state, params) -> rebuilds`` over ``k_steps`` steps (reference positions that moved)."""
    from jdem.integrate import make_step

    counted = counted_steps(make_step(system, axis_name), k_steps)
    return lambda state, params: counted(state, params)[1]


PROGRAMS = ("spread", "one_device", "single")
"""The timed programs: the K members spread over the process's devices
(:func:`jdem.members.over_members`), the same K as one vmapped batch on device 0, member 0
alone."""


def _members(case: dict):
    """(system, batched states, params, batch_params) of the case's K members."""
    import jdem
    from jdem import checked

    k = int(case["members"])
    mode = case.get("mode", "packings")
    scene, cfg = build(case)
    system = scene.system
    if mode == "params":
        return (
            system,
            checked.stack([scene.state] * k, system),
            member_params(scene.params, k),
            True,
        )
    scenes = [jdem.load_scene(c) for c in member_configs(cfg, k)]
    if any(s.system != system for s in scenes):
        raise ValueError("ensemble members compile to different Systems")
    return system, checked.stack([s.state for s in scenes], system), scene.params, False


def measure(case: dict) -> dict:
    """Compile, warm up and time the :data:`PROGRAMS` (inside a worker process); with
    ``case["single_only"]`` only the single run (the reference in a one-device process)."""
    import jax
    import numpy as np

    import jdem
    from jdem import checked, neighbors
    from jdem.integrate import ENSEMBLE_AXIS, compiled_ensemble_rollout
    from jdem.members import over_members

    k = int(case["members"])
    system, states, params, batch_params = _members(case)
    first_params = jax.tree_util.tree_map(lambda a: a[0], params) if batch_params else params
    single = jax.tree_util.tree_map(lambda a: a[0], states)
    steps = FRAMES * system.stride
    programs = {  # name: (function, state, params, members)
        "spread": (compiled_ensemble_rollout(system, FRAMES, batch_params), states, params, k),
        "one_device": (
            compiled_ensemble_rollout(system, FRAMES, batch_params, devices=1),
            states,
            params,
            k,
        ),
        "single": (jdem.compiled_rollout(system, FRAMES), single, first_params, 1),
    }
    if case.get("single_only"):
        programs = {"single": programs["single"]}
    elif len(jax.devices()) == 1:  # one GPU, or one CPU device: the spread is the one batch
        del programs["one_device"]
    out = {
        **case,
        "members": k,
        "backend": jax.default_backend(),
        "devices": len(jax.devices()),
        "n_gravel": system.n_gravel,
        "n_water": system.n_water,
    }
    compiled, current = {}, {}
    for name, (fn, state, p, _) in programs.items():
        t0 = time.perf_counter()
        compiled[name] = fn.lower(state, p).compile()
        out[f"compile_{name}_s"] = time.perf_counter() - t0

        def call(s, c=compiled[name], p=p):
            return jax.block_until_ready(c(s, p))

        (current[name], _), _, _ = checked.call(call, state, system)  # warm-up
    calls = {name: [] for name in programs}
    for _ in range(case["repeat"]):
        for name, (_, _, p, _) in programs.items():
            load = loadavg()
            t0, c0 = time.perf_counter(), time.process_time()
            new, _ = jax.block_until_ready(compiled[name](current[name], p))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            if bool(np.any(np.asarray(neighbors.overflowed(new.nbrs)))):
                raise RuntimeError(f"{name}: a list overflowed during a timed call")
            calls[name].append({"wall_s": wall, "cpu_s": cpu, "loadavg": load})
            current[name] = new
    for name, rows in calls.items():
        members = programs[name][3]
        wall = statistics.median(r["wall_s"] for r in rows)
        out[name] = {
            "calls": rows,
            "median_wall_s": wall,
            "median_cpu_s": statistics.median(r["cpu_s"] for r in rows),
            "per_member_particle_steps_per_s": members * system.n * steps / wall,
            "per_member_us_per_step": 1e6 * wall / steps / members,
        }
    out["steps"] = steps
    out["machine"] = machine()
    if case.get("single_only"):
        return out
    counter_steps = case.get("rebuild_steps") or steps
    in_axes = (0, 0 if batch_params else None)
    counter = _rebuild_counter(system, counter_steps, ENSEMBLE_AXIS)
    out["rebuilds_per_1000_steps"] = {
        "single": 1000.0
        * int(jax.jit(_rebuild_counter(system, counter_steps))(current["single"], first_params))
        / counter_steps,
        "steps_counted": counter_steps,
    }
    for name, devices in (("spread", None), ("one_device", jax.devices()[:1])):
        if name in programs:
            count = jax.jit(over_members(counter, in_axes, ENSEMBLE_AXIS, devices))
            per_member = np.asarray(count(current[name], params))
            out["rebuilds_per_1000_steps"][name] = 1000.0 * per_member.mean() / counter_steps
    if "one_device" not in programs:
        out["one_device"] = out["spread"]
        out["rebuilds_per_1000_steps"]["one_device"] = out["rebuilds_per_1000_steps"]["spread"]
    out["memory"] = {name: compiled_memory(c) for name, c in compiled.items()}
    out["capacities"] = neighbors.sizes(states.nbrs)
    out["maxrss_mb"] = maxrss_mb()
    return out


def gains(result: dict, alone: list[dict]) -> dict:
    """Per-member throughput of each ensemble program over the single run's: against the
    single run in the same process and against the best of the one-device processes
    ``alone`` (a process with several CPU devices ran one member up to 1.7 x slower)."""
    single = result["single"]["per_member_particle_steps_per_s"]
    best = max([single] + [a["single"]["per_member_particle_steps_per_s"] for a in alone])
    out = {}
    for name in ("spread", "one_device"):
        rate = result[name]["per_member_particle_steps_per_s"]
        out[name] = {"same_process": rate / single, "single_alone": rate / best}
    k = result["members"]
    out["paired_same_process"] = [
        k * s["wall_s"] / e["wall_s"]
        for e, s in zip(result["spread"]["calls"], result["single"]["calls"], strict=True)
    ]
    return out


def _cpu_us(program: dict, steps: int, members: int) -> float:
    """Median process CPU time of a timed program, µs per member-step."""
    return 1e6 * program["median_cpu_s"] / steps / members


def table(results: list[dict]) -> str:
    """Plain-text table of the ensemble cases (per-member µs per step; gains over the single
    run in a one-device process, and in the ensemble's own process; process CPU µs per
    member-step of the spread and of the single run alone: with every core busy, the spread's
    wall time per member-step is at least its CPU time over the cores)."""
    head = (
        f"{'scene':7} {'N':>5} {'prec':7} {'K':>3} {'mode':8} {'dev':>3} {'steps':>5} "
        f"{'single alone | here':>19} {'spread':>7} {'1 device':>8} "
        f"{'gain spread':>11} {'(here)':>6} {'gain 1 dev':>10} "
        f"{'cpu spread | alone':>18} "
        f"{'rebuilds/1000 1 | spread | 1 dev':>33} {'load':>5}"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        if "error" in r:
            lines.append(f"{r['scene']:7} {r['n']:>5} {r['precision']:7} error: {r['error']}")
            continue
        rb, g = r["rebuilds_per_1000_steps"], r["gains"]
        fastest = min(r["single_alone"], key=lambda a: a["single"]["per_member_us_per_step"])
        alone = fastest["single"]["per_member_us_per_step"]
        cpu_alone = _cpu_us(fastest["single"], fastest["steps"], 1)
        loads = [c["loadavg"] for name in PROGRAMS for c in r[name]["calls"]]
        lines.append(
            f"{r['scene']:7} {r['n']:>5} {r['precision']:7} {r['members']:>3} "
            f"{r.get('mode', 'packings'):8} {r['devices']:>3} {r['steps']:>5} "
            f"{alone:9.1f} | {r['single']['per_member_us_per_step']:7.1f} "
            f"{r['spread']['per_member_us_per_step']:7.1f} "
            f"{r['one_device']['per_member_us_per_step']:8.1f} "
            f"{g['spread']['single_alone']:11.2f} {g['spread']['same_process']:6.2f} "
            f"{g['one_device']['single_alone']:10.2f} "
            f"{_cpu_us(r['spread'], r['steps'], r['members']):10.1f} | {cpu_alone:5.1f} "
            f"{rb['single']:13.1f} | {rb['spread']:6.1f} | {rb['one_device']:5.1f} "
            f"{statistics.median(loads):5.1f}"
        )
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python benchmarks/ensemble.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    case_arguments(p, scenes=("seed",), sizes=(570,))
    p.add_argument("--members", type=positive(int), default=8, metavar="K", help="members K")
    p.add_argument(
        "--devices",
        type=positive(int),
        default=ENSEMBLE_DEVICES,
        help=f"CPU devices of the ensemble's process (default {ENSEMBLE_DEVICES})",
    )
    p.add_argument(
        "--mode",
        choices=("packings", "params"),
        default="packings",
        help="members differ by packing, or share one and differ by water coefficients",
    )
    p.add_argument("--worker", help=argparse.SUPPRESS)
    out_argument(p, "ensemble")
    return p


def metrics(results: list[dict]) -> dict:
    """Per-member gains of the spread and of the one-device batch over the single run alone."""
    out = {}
    for r in results:
        if "gains" in r:
            name = f"{case_name(r)}/K{r['members']}/{r.get('mode', 'packings')}"
            out[f"{name}/gain_spread"] = r["gains"]["spread"]["single_alone"]
            out[f"{name}/gain_one_device"] = r["gains"]["one_device"]["single_alone"]
            out[f"{name}/spread_us_per_member_step"] = r["spread"]["per_member_us_per_step"]
    return out


def main(argv=None) -> int:
    """Every case as K members against one, each program set in its own process."""
    args = parser().parse_args(argv)
    if args.worker:
        return worker(args.worker, measure)
    info = machine()
    print(f"ensemble on {info['cpu_model']} ({info['nproc']} cores, load {info['loadavg']})")
    results = []
    for case in cases_from(args):
        case.update(members=args.members, mode=args.mode)
        print(f"  {case_name(case)} K={args.members} ...", end=" ", flush=True)
        alone_case = {**case, "single_only": True, "devices": 1}
        alone = [run_case(alone_case, args.timeout, SCRIPT)]
        r = run_case({**case, "devices": args.devices}, args.timeout, SCRIPT)
        if r.get("backend") == "cpu" and r.get("devices", 1) > 1:  # a second one after it
            alone.append(run_case(alone_case, args.timeout, SCRIPT))
        failed = [x for x in [r] + alone if "error" in x]
        if failed:
            r = failed[0]
        else:
            r["single_alone"] = alone
            r["gains"] = gains(r, alone)
        results.append(r)
        print(
            r.get("error") or f"per-member gain {r['gains']['spread']['single_alone']:.2f}",
            flush=True,
        )
    print()
    print(table(results))
    report = {"machine": info, "command": command("ensemble", argv), "results": results}
    write_results(report, args.out, "ensemble", metrics(results))
    return 1 if any(r.get("error") for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
