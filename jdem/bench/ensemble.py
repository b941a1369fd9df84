"""``jdem bench speed --ensemble K``: K members stepped as one vmapped batch against one member.

Run by :mod:`jdem.bench.speed` in a worker process per case. The members are the case's scene
with K different packings (the lattice jitter seed of every particle block is 1 + k, ...),
or with ``--ensemble-mode params`` one packing and K parameter sets (s_E, eta_w, eta_g
scaled by 0.8 ... 1.25: a CMA-ES population, ``batch_params=True``). They are stacked with
:func:`jdem.checked.stack` and run by :func:`jdem.integrate.compiled_ensemble_rollout`; the
single run is member 0 alone (:func:`jdem.compiled_rollout`) on the same row widths.

After one warm-up call of each (which also sets the particles moving), the ensemble call and
the single call alternate ``repeat`` times, each continuing from its previous state, so that
both see the same machine load; every call records wall and process CPU time and the load.
Reported: per-member throughput (K N steps / ensemble time) against the single run's
(N steps / single time), and the rebuild rate of each (rebuilds per 1000 steps, counted in a
separate scanned copy of the step: an ensemble rebuilds every member when any needs it).
"""

from __future__ import annotations

import copy
import statistics
import sys
import time

from jdem.bench.common import (
    compiled_memory,
    counted_steps,
    loadavg,
    machine,
    maxrss_mb,
    worker,
)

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


def measure(case: dict) -> dict:
    """Compile, warm up and time K members against one (inside a worker process)."""
    import jax
    import numpy as np

    import jdem
    from jdem import checked, neighbors
    from jdem.bench.speed import FRAMES, build
    from jdem.integrate import ENSEMBLE_AXIS, compiled_ensemble_rollout

    k = int(case["ensemble"])
    mode = case.get("ensemble_mode", "packings")
    scene, cfg = build(case)
    system = scene.system
    if mode == "params":
        states = checked.stack([scene.state] * k, system)
        params = member_params(scene.params, k)
    else:
        scenes = [jdem.load_scene(c) for c in member_configs(cfg, k)]
        if any(s.system != system for s in scenes):
            raise ValueError("ensemble members compile to different Systems")
        states = checked.stack([s.state for s in scenes], system)
        params = scene.params
    batch_params = mode == "params"
    first_params = jax.tree_util.tree_map(lambda a: a[0], params) if batch_params else params
    single = jax.tree_util.tree_map(lambda a: a[0], states)
    steps = FRAMES * system.stride
    ens_fn = compiled_ensemble_rollout(system, FRAMES, batch_params)
    one_fn = jdem.compiled_rollout(system, FRAMES)

    out = {**case, "members": k, "n_gravel": system.n_gravel, "n_water": system.n_water}
    t0 = time.perf_counter()
    ens_c = ens_fn.lower(states, params).compile()
    out["compile_ensemble_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    one_c = one_fn.lower(single, first_params).compile()
    out["compile_single_s"] = time.perf_counter() - t0

    def run(compiled, p):
        def call(s):
            return jax.block_until_ready(compiled(s, p))

        return call

    (ens_state, _), states, _ = checked.call(run(ens_c, params), states, system)
    (one_state, _), single, _ = checked.call(run(one_c, first_params), single, system)
    calls = {"ensemble": [], "single": []}
    programs = {"ensemble": (ens_c, params), "single": (one_c, first_params)}
    for _ in range(case["repeat"]):
        for name in ("ensemble", "single"):
            compiled, p = programs[name]
            state = ens_state if name == "ensemble" else one_state
            load = loadavg()
            t0, c0 = time.perf_counter(), time.process_time()
            new, _ = jax.block_until_ready(compiled(state, p))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            if bool(np.any(np.asarray(neighbors.overflowed(new.nbrs)))):
                raise RuntimeError(f"{name}: a list overflowed during a timed call")
            calls[name].append({"wall_s": wall, "cpu_s": cpu, "loadavg": load})
            if name == "ensemble":
                ens_state = new
            else:
                one_state = new
    for name, rows in calls.items():
        members = k if name == "ensemble" else 1
        wall = statistics.median(r["wall_s"] for r in rows)
        cpu = statistics.median(r["cpu_s"] for r in rows)
        out[name] = {
            "calls": rows,
            "median_wall_s": wall,
            "median_cpu_s": cpu,
            "per_member_particle_steps_per_s": members * system.n * steps / wall,
            "per_member_us_per_step": 1e6 * wall / steps / members,
        }
    out["per_member_gain"] = (
        out["ensemble"]["per_member_particle_steps_per_s"]
        / out["single"]["per_member_particle_steps_per_s"]
    )
    out["per_member_gain_cpu"] = out["single"]["median_cpu_s"] * k / out["ensemble"]["median_cpu_s"]
    paired = [
        (k * s["wall_s"]) / e["wall_s"]
        for e, s in zip(calls["ensemble"], calls["single"], strict=True)
    ]
    out["per_member_gain_paired"] = paired
    counter_steps = case.get("rebuild_steps") or steps
    count_one = jax.jit(_rebuild_counter(system, counter_steps))
    count_ens = jax.jit(
        jax.vmap(
            _rebuild_counter(system, counter_steps, ENSEMBLE_AXIS),
            in_axes=(0, 0 if batch_params else None),
            axis_name=ENSEMBLE_AXIS,
        )
    )
    out["rebuilds_per_1000_steps"] = {
        "single": 1000.0 * int(count_one(one_state, first_params)) / counter_steps,
        "ensemble": 1000.0 * int(np.asarray(count_ens(ens_state, params))[0]) / counter_steps,
        "steps_counted": counter_steps,
    }
    out["steps"] = steps
    out["memory"] = {"ensemble": compiled_memory(ens_c), "single": compiled_memory(one_c)}
    out["capacities"] = neighbors.sizes(states.nbrs)
    out["maxrss_mb"] = maxrss_mb()
    out["machine"] = machine()
    return out


def table(results: list[dict]) -> str:
    """Plain-text table of the ensemble cases."""
    head = (
        f"{'scene':7} {'N':>5} {'prec':7} {'K':>3} {'mode':8} {'steps':>5} "
        f"{'single us/step':>14} {'ens us/step/member':>18} {'gain':>5} {'gain cpu':>8} "
        f"{'rebuilds/1000 1 | K':>19} {'load':>5}"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        if "error" in r:
            lines.append(f"{r['scene']:7} {r['n']:>5} {r['precision']:7} error: {r['error']}")
            continue
        rb = r["rebuilds_per_1000_steps"]
        loads = [c["loadavg"] for c in r["ensemble"]["calls"] + r["single"]["calls"]]
        lines.append(
            f"{r['scene']:7} {r['n']:>5} {r['precision']:7} {r['members']:>3} "
            f"{r.get('ensemble_mode', 'packings'):8} {r['steps']:>5} "
            f"{r['single']['per_member_us_per_step']:14.1f} "
            f"{r['ensemble']['per_member_us_per_step']:18.1f} {r['per_member_gain']:5.2f} "
            f"{r['per_member_gain_cpu']:8.2f} {rb['single']:9.1f} | {rb['ensemble']:7.1f} "
            f"{statistics.median(loads):5.1f}"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        sys.exit(worker(sys.argv[2], measure))
    raise SystemExit("jdem.bench.ensemble is run by `jdem bench speed --ensemble K`")
