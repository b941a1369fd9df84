"""What a gradient costs against a forward run and finite differences.

On the seed scene (``sabo_dam_seed``, 570 particles) over a fixed simulated time (default 0.05 s:
the collapsing water column pushes into the gravel block, nothing reaches the dam yet), three
capture profiles of the one definition (``jdem.observe.make_profiles_fn``, smooth), recorded per
frame as a calibration loss records them, as functions of theta = (eta_w, eta_g, s_E): the water
front [m], the mean deposit height [m] and the captured fraction [-] at the end (the last has
zero derivatives until gravel reaches the dam line):

- ``forward``: one jitted rollout (the cost unit);
- ``jacfwd``: the full 3 x 3 Jacobian in forward mode (3 tangents carried through the scan);
- ``jacrev``: the same Jacobian in reverse mode (3 VJPs through the checkpointed scan);
- ``grad``: the reverse-mode gradient of one scalar (the water front), what a calibration loss
  needs;
- ``fd``: what a user of a non-differentiable engine (LAMMPS) does instead: central finite
  differences, 2P + 1 = 7 forward runs (relative step ``--fd-step``), timed as 7 calls of the
  compiled forward function (no recompile: theta is traced).

Each mode runs in a fresh Python process (``getrusage`` peak memory per mode), compiles once,
then is timed (best of ``--repeat`` calls); XLA's temporary buffer size of the compiled
function is reported too. The parent checks that the Jacobians agree (jacfwd = jacrev, grad =
its row, FD close to them) and writes JSON.

Example (what docs/PERFORMANCE.md reports)::

    python benchmarks/gradient.py --duration 0.05 --precision float64
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from common import (
    command,
    compiled_memory,
    machine,
    maxrss_mb,
    out_argument,
    positive,
    run_case,
    worker,
    write_results,
)

SCRIPT = Path(__file__).resolve()

MODES = ("forward", "jacfwd", "jacrev", "grad", "fd")
PARAMETERS = ("eta_w", "eta_g", "s_E")
NAMES = tuple(f"water.{p}" for p in PARAMETERS)
OBSERVABLES = ("water_front", "mean_deposit_height", "captured_fraction")


def observables_fn(scene):
    """theta (3,) -> the three observables (3,) over the scene's rollout (pure).

    The observables are capture profiles of the one definition, ``jdem.observe.make_profiles_fn``
    (smooth, width 1 mm), recorded per frame as the calibration records them: the water front
    at the end [m], the mean deposit height over the flume at the end [m] (it moves as soon as
    the water pushes the gravel), and the smooth captured fraction at the end [-].
    """
    import jax.numpy as jnp

    import jdem
    from jdem import observe
    from jdem.params import replace_leaves

    profiles = observe.make_profiles_fn(
        scene, width=1e-3, names=["water_front", "deposit_height", "captured_fraction"]
    )
    rollout = jdem.make_rollout(scene.system, scene.n_frames, record=lambda s, _: profiles(s))

    def observables(theta):
        params = replace_leaves(scene.params, dict(zip(NAMES, theta, strict=True)))
        _, rec = rollout(scene.state, params)
        return jnp.stack(
            [
                rec["water_front"][-1],
                jnp.mean(rec["deposit_height"][-1]),
                rec["captured_fraction"][-1],
            ]
        )

    return observables


def _fd_jacobian(forward, theta, step):
    """Central differences with relative step ``step``: 2P + 1 calls (the +1 is the value)."""
    import jax

    value = np.asarray(jax.block_until_ready(forward(theta)))
    cols = []
    for i in range(len(theta)):
        h = step * float(theta[i])
        e = np.zeros(len(theta))
        e[i] = h
        up = np.asarray(jax.block_until_ready(forward(theta + e)))
        down = np.asarray(jax.block_until_ready(forward(theta - e)))
        cols.append((up - down) / (2 * h))
    return value, np.stack(cols, 1)


def measure(case: dict) -> dict:
    """Compile and time one mode (run in a worker process)."""
    import jax
    import jax.numpy as jnp

    import jdem

    rss_start = maxrss_mb()
    scene = jdem.load_scene(
        case["scene"],
        {
            "precision": case["precision"],
            "duration": case["duration"],
            "output_interval": case["duration"] / case["frames"],
        },
    )
    w = scene.params.water
    theta = jnp.asarray([w.eta_w, w.eta_g, w.s_E], scene.state.position.dtype)
    observables = observables_fn(scene)
    mode = case["mode"]
    fn = {
        "forward": observables,
        "fd": observables,
        "jacfwd": jax.jacfwd(observables),
        "jacrev": jax.jacrev(observables),
        "grad": jax.grad(lambda th: observables(th)[0]),
    }[mode]
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(theta).compile()
    compile_s = time.perf_counter() - t0
    times, result = [], None
    for _ in range(case["repeat"]):
        t0 = time.perf_counter()
        if mode == "fd":
            value, jac = _fd_jacobian(compiled, theta, case["fd_step"])
            result = {"value": value.tolist(), "jacobian": jac.tolist()}
        else:
            out = np.asarray(jax.block_until_ready(compiled(theta)))
            key = {"forward": "value", "grad": "gradient"}.get(mode, "jacobian")
            result = {key: out.tolist()}
        times.append(time.perf_counter() - t0)
    return {
        **case,
        **result,
        "n": scene.system.n,
        "steps": scene.n_frames * scene.system.stride,
        "dt": scene.dt,
        "theta": np.asarray(theta).tolist(),
        "compile_s": compile_s,
        "run_s": times,
        "best_s": min(times),
        "memory": compiled_memory(compiled),
        "maxrss_mb": maxrss_mb(),
        "rss_start_mb": rss_start,
        "loadavg": os.getloadavg()[0],
    }


def compare(results: dict) -> dict:
    """Agreement between the modes' derivatives (max relative difference per pair)."""

    def rel(a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        return float(np.max(np.abs(a - b) / (np.abs(b) + 1e-12 * np.max(np.abs(b)) + 1e-300)))

    out = {}
    jf = results.get("jacfwd", {}).get("jacobian")
    if jf is not None:
        if "jacobian" in results.get("jacrev", {}):
            out["jacrev_vs_jacfwd"] = rel(results["jacrev"]["jacobian"], jf)
        if "gradient" in results.get("grad", {}):
            out["grad_vs_jacfwd_row"] = rel(results["grad"]["gradient"], np.asarray(jf)[0])
        if "jacobian" in results.get("fd", {}):
            out["fd_vs_jacfwd"] = rel(results["fd"]["jacobian"], jf)
    return out


def table(results: dict) -> str:
    base = results.get("forward", {}).get("best_s")
    lines = [
        f"{'mode':8} {'run s':>8} {'x forward':>9} {'compile s':>9} {'XLA tmp MB':>10} "
        f"{'maxRSS MB':>9}  derivatives",
        "-" * 78,
    ]
    what = {
        "forward": "value (3 observables)",
        "jacfwd": "3 x 3 Jacobian",
        "jacrev": "3 x 3 Jacobian",
        "grad": "gradient of 1 scalar",
        "fd": "3 x 3 Jacobian (2P+1 = 7 runs)",
    }
    for mode in MODES:
        r = results.get(mode)
        if not r:
            continue
        if "error" in r:
            lines.append(f"{mode:8} error: {r['error']}")
            continue
        ratio = r["best_s"] / base if base else float("nan")
        tmp = r["memory"].get("temp_mb", float("nan"))
        lines.append(
            f"{mode:8} {r['best_s']:8.2f} {ratio:9.2f} {r['compile_s']:9.1f} {tmp:10.1f} "
            f"{r['maxrss_mb']:9.0f}  {what[mode]}"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python benchmarks/gradient.py", description=__doc__.split("\n")[0]
    )
    p.add_argument("--scene", default="sabo_dam_seed")
    p.add_argument("--duration", type=positive(float), default=0.05, help="simulated time [s]")
    p.add_argument("--frames", type=positive(int), default=10, help="output frames (checkpoints)")
    p.add_argument("--precision", choices=("float32", "float64"), default="float64")
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--repeat", type=positive(int), default=2)
    p.add_argument("--fd-step", type=float, default=1e-4, help="relative FD step")
    p.add_argument("--timeout", type=positive(float), default=3600.0, help="per mode [s]")
    out_argument(p, "gradient")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return worker(args.worker, measure)
    results = {}
    for mode in args.modes.split(","):
        case = {
            "mode": mode,
            "scene": args.scene,
            "duration": args.duration,
            "frames": args.frames,
            "precision": args.precision,
            "repeat": args.repeat,
            "fd_step": args.fd_step,
        }
        print(f"  {mode} ...", flush=True)
        results[mode] = run_case(case, args.timeout, SCRIPT)
    agreement = compare(results)
    text = table(results)
    print(text)
    for key, value in agreement.items():
        print(f"  {key}: max relative difference {value:.2e}")
    report = {
        "machine": machine(),
        "command": command("gradient", argv),
        "results": results,
        "agreement": agreement,
    }
    metrics = {f"{mode}/best_s": r["best_s"] for mode, r in results.items() if "best_s" in r}
    metrics.update(
        {
            f"{mode}/temp_mb": r["memory"]["temp_mb"]
            for mode, r in results.items()
            if "temp_mb" in r.get("memory", {})
        }
    )
    write_results(report, args.out, "gradient", metrics)
    return 1 if any("error" in r for r in results.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
