"""Command line: ``jdem run | plot | scenes | bench``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _run(args):
    from jdem import io
    from jdem.runner import SimulationError, run
    from jdem.scene import load_scene, parse_override

    overrides = dict(parse_override(item) for item in args.set)
    if args.resume:
        text, stored = io.run_scene_source(args.resume)
        scene = load_scene(_scene_file(text, args.resume), {**stored, **overrides})
        out = args.resume
    else:
        if not args.scene:
            raise SystemExit("jdem run: give a scene name or file (or --resume RUN.h5)")
        scene = load_scene(args.scene, overrides)
        out = args.output or f"runs/{scene.name}.h5"
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    for warning in scene.warnings:
        print(f"jdem: warning: {warning}", file=sys.stderr)
    s = scene.system
    print(
        f"jdem: scene {scene.name!r}: {s.n_gravel} gravel, {s.n_water} water, "
        f"{len(s.planes)} walls, {len(s.pillars)} pillars; terms: {', '.join(sorted(s.terms))}"
    )
    print(
        f"jdem: dt = {scene.dt:.4g} s (limit {scene.limit.dt:.4g} s, {scene.limit.term}), "
        f"{scene.n_frames} frames of {s.stride} steps, {s.precision} -> {out}"
    )
    try:
        result, _ = run(scene, out, resume=bool(args.resume), progress=not args.quiet)
    except SimulationError as err:
        print(f"jdem: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"\njdem: interrupted; frames so far are in {out}; continue with "
            f"`jdem run --resume {out}`",
            file=sys.stderr,
        )
        return 130
    print(
        f"jdem: wrote {result.frames_written} frames to {out} in {result.wall_seconds:.1f} s "
        f"(compile {result.compile_seconds:.1f} s, {result.particle_steps_per_second:,.0f} "
        f"particle-steps/s after compile, {result.replays} overflow replays)"
    )
    return 0


def _scene_file(text: str, run_path: str) -> Path:
    """Write the scene text stored in a run file next to it, to reload it by path."""
    path = Path(run_path).with_suffix(".scene.toml")
    path.write_text(text)
    return path


def _plot(args):
    from jdem.plot import plot_run

    times = [float(t) for t in args.times.split(",")] if args.times else None
    for path in plot_run(args.run, args.out, times, animation=args.animate):
        print(f"jdem: wrote {path}")
    return 0


def _scenes(_args):
    from jdem.scene import shipped_scenes

    print("\n".join(shipped_scenes()))
    return 0


def _bench(args):
    import importlib

    module = importlib.import_module(f"jdem.bench.{args.which}")
    return module.main(args.rest) or 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jdem", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scene to its duration, writing an HDF5 file")
    p.add_argument("scene", nargs="?", help="shipped scene name or path to a .toml file")
    p.add_argument("-o", "--output", help="HDF5 output (default runs/SCENE.h5)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scene key, e.g. --set duration=0.05 --set water.s_E=0.01",
    )
    p.add_argument("--resume", metavar="RUN.h5", help="continue an interrupted run")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(fn=_run)
    p = sub.add_parser("plot", help="draw snapshots, profiles and an animation of a run")
    p.add_argument("run", help="HDF5 run file")
    p.add_argument("--times", help="comma-separated snapshot times [s] (default: 6 even)")
    p.add_argument("--out", help="output folder (default: next to the run file)")
    p.add_argument("--animate", action="store_true", help="also write an animation (GIF/MP4)")
    p.set_defaults(fn=_plot)
    p = sub.add_parser("scenes", help="list the shipped scenes")
    p.set_defaults(fn=_scenes)
    p = sub.add_parser("bench", help="benchmarks: speed | accuracy | stability | gradient")
    p.add_argument("which", choices=("speed", "accuracy", "stability", "gradient"))
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(fn=_bench)
    args = parser.parse_args(argv)
    from jdem.schema import SceneError

    try:
        return args.fn(args)
    except SceneError as err:
        print(f"jdem: scene error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
