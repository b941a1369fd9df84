"""What the benchmarks share: the machine's description, memory figures, the worker protocol
that runs each case in a fresh Python process (so that peak memory and the float64 switch belong
to one case), the scaled-scene cases of ``speed.py``, ``ensemble.py`` and ``vs_lammps.py``, the
small dam break of ``stability.py`` and ``extremes.py``, and the results file.

A benchmark script with ``measure(case: dict) -> dict`` and a ``--worker`` option that calls
:func:`worker` is run case by case with ``run_case(case, timeout, script=Path(__file__))``.
Every script writes one JSON results file whose ``"metrics"`` table (name -> number) is what
``compare.py`` divides between two revisions.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
"""Default folder of the results files (``results/NAME.json``)."""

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


def run_case(case: dict, timeout: float, script: Path) -> dict:
    """Run ``script``'s worker for ``case`` in a fresh process; its result, plus ``wall_s``.

    ``case["cpus"]`` pins the worker to that many cores (taskset, before the interpreter
    starts, so that XLA sizes its thread pool to them); ``case["devices"]`` gives its JAX CPU
    backend that many devices (``JDEM_CPU_DEVICES``, :mod:`jdem.members`).
    """
    env = dict(os.environ)
    if case.get("devices"):
        env["JDEM_CPU_DEVICES"] = str(case["devices"])
    cmd = [sys.executable, str(script), "--worker", json.dumps(case)]
    if case.get("cpus"):
        env.setdefault("OMP_NUM_THREADS", str(case["cpus"]))
        cores = sorted(os.sched_getaffinity(0))[: case["cpus"]]
        if not shutil.which("taskset"):
            raise SystemExit("--cpus needs taskset (util-linux)")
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


def write_results(report: dict, out: str | None, name: str, metrics: dict) -> Path:
    """Write ``report`` with its ``metrics`` (name -> number) and the end load as one JSON file:
    ``out``, or ``results/NAME.json`` beside the scripts. Returns the path."""
    path = Path(out) if out else RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    report = {**report, "metrics": metrics, "loadavg_end": loadavg()}
    path.write_text(json.dumps(report, indent=1, default=float))
    print(f"written {path}")
    return path


def command(name: str, argv) -> str:
    """The command line that ran script ``name`` with ``argv`` (None: this process's)."""
    return " ".join([f"python benchmarks/{name}.py", *(sys.argv[1:] if argv is None else argv)])


def out_argument(p: argparse.ArgumentParser, name: str) -> None:
    """The ``-o/--out`` option every script has (compare.py passes it)."""
    p.add_argument(
        "-o", "--out", help=f"JSON results file (default: benchmarks/results/{name}.json)"
    )


# --------------------------------------------------------------------------- scaled-scene cases

SCENES = {"gravel": "gravel", "water": "water", "seed": "mixed", "mixed": "mixed"}
"""Scene names on the command line -> compositions of :func:`jdem.scaling.scaled_scene`."""
DEFAULT_SIZES = (570, 5000, 50000)
PRECISIONS = ("float32", "float64")
WORK_PER_CALL = 1.0e6
"""Default particle-steps per timed call (sets --steps auto) [-]."""
FRAMES = 10
"""Frames per rollout call; steps per call = FRAMES x stride."""


def auto_steps(n: int) -> int:
    """Steps per timed call: about WORK_PER_CALL particle-steps, 100..1000, x FRAMES."""
    steps = min(1000, max(100, round(WORK_PER_CALL / max(n, 1))))
    return FRAMES * max(1, round(steps / FRAMES))


def case_arguments(p: argparse.ArgumentParser, scenes=("gravel", "water", "seed"), sizes=None):
    """The options that choose the scaled-scene cases (scenes, sizes, precisions, lists)."""
    p.add_argument(
        "--scenes",
        type=csv_list(str),
        default=list(scenes),
        help=f"comma list of gravel, water, seed (= mixed) [default: {','.join(scenes)}]",
    )
    sizes = list(sizes or DEFAULT_SIZES)
    p.add_argument(
        "--sizes",
        type=csv_list(positive(int)),
        default=sizes,
        help=f"comma list of particle counts N [default: {','.join(map(str, sizes))}]",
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
    p.add_argument("--repeat", type=positive(int), default=2, help="timed calls per case")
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
        "--no-pillars",
        action="store_true",
        help="drop the dam pillars (isolates particle-particle and wall costs)",
    )
    p.add_argument("--cpus", type=int, default=0, help="pin each worker to this many cores")
    p.add_argument("--timeout", type=positive(float), default=290.0, help="seconds per case")


def case_for(args, scene: str, n: int, precision: str, cpus=None) -> dict:
    """One case of the options :func:`case_arguments` defines (``cpus`` overrides --cpus)."""
    steps = auto_steps(n) if args.steps == "auto" else int(args.steps)
    if steps % FRAMES:
        raise SystemExit(f"--steps {steps} is not a multiple of {FRAMES}")
    case = {
        "scene": scene,
        "n": n,
        "precision": precision,
        "steps": steps,
        "repeat": args.repeat,
        "skin": args.skin,
        "capacity_multiplier": args.capacity_multiplier,
        "min_capacity": args.min_capacity,
        "cell_list": args.cell_list,
        "no_pillars": args.no_pillars,
        "cpus": args.cpus if cpus is None else cpus,
    }
    return case


def cases_from(args) -> list[dict]:
    """Every scene x size x precision case of the command line."""
    unknown = [s for s in args.scenes if s not in SCENES]
    if unknown:
        raise SystemExit(f"unknown scene(s) {unknown}; choose from {list(SCENES)}")
    bad = [p for p in args.precisions if p not in PRECISIONS]
    if bad:
        raise SystemExit(f"unknown precision(s) {bad}; choose from {list(PRECISIONS)}")
    return [
        case_for(args, scene, n, prec)
        for scene in args.scenes
        for n in args.sizes
        for prec in args.precisions
    ]


def case_name(case: dict) -> str:
    """``scene/N/precision`` (the metrics' prefix)."""
    return f"{case['scene']}/{case['n']}/{case['precision']}"


def build(case: dict):
    """(Scene, scene dict) of a case: the seed geometry scaled to ``case["n"]`` particles."""
    import jdem
    from jdem.scaling import scaled_scene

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


# --------------------------------------------------------------------------- the small dam break

BASE = {"s_E": 1e-2, "kn": 1e4, "eta_w": 2e4, "eta_g": 1.0}
"""Water and contact coefficients of :func:`mini_scene` and the centre of the stability grid."""
STRIDE = 20
"""Steps per frame of the small dam break (static: fixed while dt varies)."""
CHUNK_FRAMES = 10
"""Frames per chunk of the small dam break."""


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
    from jdem.scaling import seed_scene

    seed = seed_scene()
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
        title="Mini sabo dam (stability benchmark)",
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
