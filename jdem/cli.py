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

    from jdem.bench import MODULES

    module = importlib.import_module(f"jdem.bench.{MODULES[args.which]}")
    return module.main(args.rest) or 0


def _data_import(args):
    import dataclasses

    from jdem.measured import DataError, MeasuredData, import_csv, read_measured, write_measured

    options = ("observable", "coordinate_column", "value_column", "sigma_column", "sigma")
    options += ("units", "coordinate_units", "time", "value_scale", "coordinate_scale")
    series = import_csv(
        args.csv, source=args.source or "", **{k: getattr(args, k) for k in options}
    )
    out = Path(args.output)
    if out.exists() and args.append:
        data = read_measured(out)
        if args.id in data.series:
            raise DataError(f"{out}: series/{args.id} exists; choose another --id")
        changes = {"series": {**data.series, args.id: series}}
        changes.update({k: getattr(args, k) for k in ("title", "notes") if getattr(args, k)})
        data = dataclasses.replace(data, **changes)
    elif out.exists() and not args.force:
        raise DataError(f"{out}: exists; give --append to add a series or --force to replace it")
    else:
        if not args.source:
            raise DataError(f"{out}: a new data file needs --source (citation or lab/instrument)")
        data = MeasuredData(
            title=args.title or Path(args.csv).stem,
            source=args.source,
            notes=args.notes or "",
            series={args.id: series},
        )
    write_measured(out, data)
    print(f"jdem: wrote series/{args.id} ({len(series)} points, {series.observable}) to {out}")
    return 0


def _data_show(args):
    from jdem.measured import read_measured, summary

    print(f"{args.file}:")
    print(summary(read_measured(args.file), values=args.values))
    return 0


def _add_data_commands(sub):
    """``jdem data import | show``: measured data for calibration (docs/DATA.md)."""
    from jdem.measured import OBSERVABLES

    data = sub.add_parser("data", help="measured data for calibration: import CSV, show a file")
    cmds = data.add_subparsers(dest="data_command", required=True)
    p = cmds.add_parser("import", help="add a CSV series to a measured-data HDF5 file")
    p.add_argument("csv", help="CSV file: a header line, then rows; '#' lines are comments")
    p.add_argument("-o", "--output", required=True, help="measured-data HDF5 file to write")
    p.add_argument("--id", required=True, help="series id, e.g. water_front")
    p.add_argument("--observable", required=True, choices=list(OBSERVABLES))
    p.add_argument("--coordinate-column", required=True, help="column of times or x positions")
    p.add_argument("--value-column", required=True, help="column of measured values")
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument("--sigma-column", help="column of one-standard-deviation uncertainties")
    group.add_argument("--sigma", type=float, help="one uncertainty for every point (in --units)")
    p.add_argument("--units", required=True, help="units of value and sigma: m, mm, N, L, %%, 1")
    p.add_argument("--coordinate-units", required=True, help="s, ms, m, mm, ... or 1")
    p.add_argument("--time", type=float, help="when a deposit profile was measured [s]")
    p.add_argument("--value-scale", help="dimensionless value: formula of its SI factor, e.g. L")
    p.add_argument("--coordinate-scale", help="dimensionless coordinate, e.g. 'sqrt(L/(2*g))'")
    p.add_argument("--source", help="citation or lab/instrument (required for a new file)")
    p.add_argument("--title", help="one-line title of the file (default: the CSV's name)")
    p.add_argument("--notes", help="free text: conditions, how sigma was chosen")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--append", action="store_true", help="add the series to an existing file")
    group.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(fn=_data_import)
    p = cmds.add_parser("show", help="summarise a measured-data file")
    p.add_argument("file", help="measured-data HDF5 file")
    p.add_argument("--values", action="store_true", help="also print every point")
    p.set_defaults(fn=_data_show)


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
    _add_data_commands(sub)
    args = parser.parse_args(argv)
    from jdem.measured import DataError
    from jdem.schema import SceneError

    try:
        return args.fn(args)
    except SceneError as err:
        print(f"jdem: scene error: {err}", file=sys.stderr)
        return 2
    except DataError as err:
        print(f"jdem: data error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
