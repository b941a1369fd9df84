"""Helpers every benchmark shares: the machine's description, memory figures, and the worker
protocol that runs each case in a fresh Python process (so that peak memory and the float64
switch belong to one case).

A benchmark module ``M`` with ``measure(case: dict) -> dict`` and a ``--worker`` option that
calls :func:`worker` is run case by case with ``run_case(case, timeout, module="jdem.bench.M")``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

RESULT_TAG = "JDEM-BENCH-RESULT "
"""Prefix of the line on which a worker prints its JSON result."""


def machine() -> dict:
    """CPU model, core counts, load average, library versions and JAX devices of this machine."""
    model = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    info = {
        "cpu_model": model or platform.processor(),
        "nproc": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }
    with contextlib.suppress(Exception):
        import jax

        info["jax"] = jax.__version__
        info["backend"] = jax.default_backend()
        info["devices"] = [str(d) for d in jax.devices()]
    return info


def loadavg() -> float | None:
    """The 1-minute load average (recorded with every timing: this machine is shared)."""
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def maxrss_mb() -> float:
    """Peak resident set size of this process [MiB] (Linux reports KiB)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1024.0 if sys.platform != "darwin" else rss / 2**20


def compiled_memory(compiled) -> dict:
    """XLA's buffer sizes of a compiled function [MiB]: arguments, outputs, temporaries, code."""
    out = {}
    with contextlib.suppress(Exception):
        m = compiled.memory_analysis()
        for key in (
            "argument_size_in_bytes",
            "output_size_in_bytes",
            "temp_size_in_bytes",
            "generated_code_size_in_bytes",
        ):
            out[key.replace("_size_in_bytes", "_mb")] = getattr(m, key) / 2**20
    return out


def device_peak_mb():
    """Peak bytes in use on the first device [MiB] where the backend reports it (GPUs)."""
    import jax

    with contextlib.suppress(Exception):
        stats = jax.local_devices()[0].memory_stats()
        if stats and "peak_bytes_in_use" in stats:
            return stats["peak_bytes_in_use"] / 2**20
    return None


def worker(spec: str, measure_fn) -> int:
    """Run ``measure_fn`` on a JSON case and print its JSON result (errors are results too)."""
    case = json.loads(spec)
    try:
        result = measure_fn(case)
    except Exception as err:  # reported, not raised: the parent prints and records it
        import traceback

        result = {
            **case,
            "error": f"{type(err).__name__}: {err}",
            "traceback": traceback.format_exc()[-4000:],
        }
    print(RESULT_TAG + json.dumps(result), flush=True)
    return 0


def run_case(case: dict, timeout: float, module: str) -> dict:
    """Run ``module``'s worker for ``case`` in a fresh process; its result, plus ``wall_s``.

    ``case["cpus"]`` pins the worker to that many cores (taskset, before the interpreter
    starts, so that XLA sizes its thread pool to them); ``case["devices"]`` gives its JAX CPU
    backend that many devices (``JDEM_CPU_DEVICES``, :mod:`jdem.members`).
    """
    env = dict(os.environ)
    if case.get("devices"):
        env["JDEM_CPU_DEVICES"] = str(case["devices"])
    cmd = [sys.executable, "-m", module, "--worker", json.dumps(case)]
    if case.get("cpus"):
        env.setdefault("OMP_NUM_THREADS", str(case["cpus"]))
        cores = sorted(os.sched_getaffinity(0))[: case["cpus"]]
        if not shutil.which("taskset"):
            raise SystemExit("jdem bench: --cpus needs taskset (util-linux)")
        cmd = ["taskset", "-c", ",".join(map(str, cores))] + cmd
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {**case, "error": f"timed out after {timeout:.0f} s", "wall_s": timeout}
    for line in proc.stdout.splitlines()[::-1]:
        if line.startswith(RESULT_TAG):
            result = json.loads(line.split(" ", 1)[1])
            result["wall_s"] = time.perf_counter() - t0
            return result
    return {**case, "error": f"worker exited {proc.returncode}: {proc.stderr[-2000:]}"}


def positive(kind):
    """argparse type: a ``kind`` (int or float) greater than 0."""

    def parse(text):
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{text}: must be > 0")
        return value

    return parse


def csv_list(kind):
    """argparse type: a comma-separated list of ``kind``."""

    def parse(text):
        return [kind(t.strip()) for t in text.split(",") if t.strip()]

    return parse


def counted_steps(step, k: int, forced: bool = False):
    """``run(state, params) -> (state, rebuilds)``: ``k`` scanned calls of ``step`` and how
    many of them rebuilt the lists (a list's reference positions moved). ``forced``: every
    list is marked stale before each step, so every step rebuilds."""
    import jax
    import jax.numpy as jnp

    from jdem import neighbors

    def run(state, params):
        def body(carry, _):
            s, count = carry
            if forced:
                s = s.replace(nbrs=neighbors.force_rebuild(s.nbrs))
            new = step(s, params)
            moved = [
                jnp.any(
                    new.nbrs[name].candidates.reference_position
                    != s.nbrs[name].candidates.reference_position
                )
                for name in new.nbrs
            ]
            rebuilt = jnp.any(jnp.stack(moved)) if moved else jnp.asarray(False)
            return (new, count + rebuilt.astype(jnp.int32)), None

        return jax.lax.scan(body, (state, jnp.asarray(0, jnp.int32)), None, length=k)[0]

    return run


def best_of(fn, repeat: int) -> tuple[float, list[float]]:
    """Best wall time of ``repeat`` calls of ``fn()`` (which must block until done) [s]."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), times
