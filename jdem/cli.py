"""Command line: ``jdem run | plot | export | scenes | bench | data | synth | calibrate``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from jdem.bench.common import positive


class UsageError(ValueError):
    """The command line itself is wrong (exit code 2)."""


RESUME_KEYS = ("duration", "chunk_frames", "title", "description")
"""Top-level keys a resumed run may change (plus observe.*): none changes its frames so far."""


def _resumable_override(key: str) -> bool:
    return key in RESUME_KEYS or key == "observe" or key.startswith("observe.")


def _resume_scene(args, overrides):
    """The scene of the run file ``args.resume``, with the overrides a resume allows."""
    from jdem import io
    from jdem.scene import load_scene_text, scene_config

    if args.scene:
        raise io.RunFileError(
            f"give either a scene or --resume {args.resume}, not both: the run file holds its "
            f"scene (jdem run --resume {args.resume} [--set duration=...])"
        )
    refused = [k for k in overrides if not _resumable_override(k)]
    if refused:
        raise io.RunFileError(
            f"--resume {args.resume}: --set {', '.join(refused)} would change the run in the "
            f"file; on resume only {', '.join(RESUME_KEYS)} and observe.* can change: start a "
            f"new run (-o NEW.h5) to change the scene"
        )
    attrs = io.check_run_file(args.resume)
    name, text, stored = io.run_scene_source(args.resume)
    cfg = scene_config(name, text, stored)
    if cfg["output_interval"] is None and cfg["output_stride"] is None:
        # the default spacing is duration / 50: keep the file's when the duration changes
        stored = {**stored, "output_interval": cfg["duration"] / 50}
    scene = load_scene_text(name, text, {**stored, **overrides})
    return scene, attrs


def _print_plan(scene, out):
    for warning in scene.warnings:
        print(f"jdem: warning: {warning}", file=sys.stderr)
    s = scene.system
    print(
        f"jdem: scene {scene.name!r}: {s.n_gravel} gravel, {s.n_water} water, "
        f"{len(s.planes)} walls, {len(s.pillars)} pillars; terms: {', '.join(sorted(s.terms))}"
    )
    print(
        f"jdem: dt = {scene.dt:.4g} s (limit {scene.limit.dt:.4g} s, {scene.limit.term}), "
        f"{scene.n_frames} frames of {s.stride} steps, {s.precision} -> {out}",
        flush=True,
    )


def _new_output(args, scene) -> str:
    from jdem.io import RunFileError

    out = args.output or f"runs/{scene.name}.h5"
    if Path(out).is_dir():
        raise RunFileError(f"-o {out}: is a directory; give a file name, e.g. {out}/run.h5")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    return out


def _run(args):
    from jdem import interrupts
    from jdem.checked import ListOverflowError
    from jdem.runner import SimulationError, run
    from jdem.scene import load_scene, parse_override

    with interrupts.deferred() as stop:
        overrides = dict(parse_override(item) for item in args.set)
        if args.resume:
            scene, attrs = _resume_scene(args, overrides)
            out = args.resume
            if attrs["status"] == "complete" and attrs["frames_written"] == scene.n_frames:
                print(f"jdem: {out} is complete ({scene.n_frames} frames); nothing to resume")
                return 0
        else:
            if not args.scene:
                raise UsageError("jdem run: give a scene name or file (or --resume RUN.h5)")
            scene = load_scene(args.scene, overrides)
            out = _new_output(args, scene)
        if stop.signum is not None:
            print("jdem: interrupted while loading the scene; nothing was written", file=sys.stderr)
            return 128 + stop.signum
        _print_plan(scene, out)
        try:
            result, _ = run(scene, out, resume=bool(args.resume), progress=not args.quiet)
        except (SimulationError, ListOverflowError) as err:
            print(f"jdem: error: {err}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as err:
            print(
                f"jdem: interrupted; frames so far are in {out}; continue with "
                f"`jdem run --resume {out}`",
                file=sys.stderr,
            )
            return 128 + getattr(err, "signum", 2)
    print(
        f"jdem: wrote {result.frames_written} frames to {out} in {result.wall_seconds:.1f} s "
        f"(compile {result.compile_seconds:.1f} s, {result.particle_steps_per_second:,.0f} "
        f"particle-steps/s after compile, {result.replays} overflow replays)"
    )
    return 0


def _plot(args):
    from jdem.plot import plot_run

    try:
        times = [float(t) for t in args.times.split(",")] if args.times else None
    except ValueError as err:
        raise UsageError(f"--times {args.times!r}: give times in s, e.g. 0,0.1,0.2") from err
    for path in plot_run(args.run, args.out, times, animation=args.animate):
        print(f"jdem: wrote {path}")
    return 0


def _export(args):
    from jdem.export import FORMATS

    path = FORMATS[args.format](args.run, args.output)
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
    p = sub.add_parser("export", help="write a run as XDMF (ParaView) or a LAMMPS dump (OVITO)")
    p.add_argument("run", help="HDF5 run file")
    p.add_argument("--format", required=True, choices=("xdmf", "lammps-dump"))
    p.add_argument("-o", "--output", help="output file (default: beside the run, .xdmf / .dump)")
    p.set_defaults(fn=_export)
    p = sub.add_parser("scenes", help="list the shipped scenes")
    p.set_defaults(fn=_scenes)
    p = sub.add_parser("bench", help="benchmarks: speed | accuracy | stability | gradient")
    p.add_argument("which", choices=("speed", "accuracy", "stability", "gradient"))
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(fn=_bench)
    _add_data_commands(sub)
    _add_calibration_commands(sub)
    args = parser.parse_args(argv)
    from jdem import compile_cache

    compile_cache.enable()
    return _guarded(args)


def _guarded(args) -> int:
    """Run a subcommand; user errors end in one message and exit code 2, never a traceback."""
    from jdem.calibrate.space import SpaceError
    from jdem.calibrate.spec import FitError
    from jdem.interrupts import Interrupted
    from jdem.io import RunFileError
    from jdem.measured import DataError
    from jdem.schema import SceneError
    from jdem.validate import ParamsError

    try:
        return args.fn(args)
    except SceneError as err:
        print(f"jdem: scene error: {err}", file=sys.stderr)
    except DataError as err:
        print(f"jdem: data error: {err}", file=sys.stderr)
    except (FitError, SpaceError) as err:
        print(f"jdem: fit error: {err}", file=sys.stderr)

    except (RunFileError, ParamsError, UsageError) as err:
        print(f"jdem: error: {err}", file=sys.stderr)
    except OSError as err:
        print(f"jdem: error: {err.filename or ''}: {err.strerror or err}", file=sys.stderr)
    except KeyboardInterrupt as err:
        print("jdem: interrupted", file=sys.stderr)
        return 128 + (err.signum if isinstance(err, Interrupted) else 2)
    return 2


def _use_devices(args) -> None:
    """The CPU devices an ensemble command spreads its members over (jdem.members): the
    default only where JAX has not started yet (cli.main called inside a session keeps it)."""
    from jdem.members import ENSEMBLE_DEVICES, ENV, use_cpu_devices

    if args.devices is None:
        if not os.environ.get(ENV):  # else applied at import
            use_cpu_devices(ENSEMBLE_DEVICES, started_ok=True)
    else:
        use_cpu_devices(args.devices)


def _synth(args):
    from jdem.calibrate import synth
    from jdem.measured import summary, write_measured
    from jdem.scene import load_scene, parse_override

    _use_devices(args)
    overrides = dict(parse_override(item) for item in args.set)
    scene = load_scene(args.scene, overrides)
    deposit = [float(t) for t in args.deposit_times.split(",")] if args.deposit_times else []
    names = args.observables.split(",")
    if deposit and "deposit_height" not in names:
        names.append("deposit_height")
    series = synth.template(scene, names, args.every, deposit)
    data = synth.synthesize(
        args.scene, overrides, series, args.members, args.packing, args.noise, args.seed
    )
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    write_measured(args.output, data)
    print(summary(data))
    print(f"jdem: wrote {args.output}")
    return 0


def _calibrate(args):
    from jdem.calibrate.fit import run_fit
    from jdem.calibrate.spec import FitError, load_fit

    _use_devices(args)
    spec = load_fit(args.fit)
    out = args.output or str(Path("runs") / (Path(args.fit).stem + ".h5"))
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    if (args.resume or args.report) and not Path(out).is_file():
        raise FitError(f"the fit file {out} does not exist (give it with -o)")
    if args.trust:
        return _trust(spec, out)
    try:
        results = run_fit(spec, out, resume=args.resume, report_only=args.report)
    except KeyboardInterrupt as err:
        again = "--report" if args.report else "--resume"
        print(
            f"\njdem: interrupted; the iterations (and packings of the uncertainty) so far are "
            f"in {out}; continue with `jdem calibrate {args.fit} -o {out} {again}`",
            file=sys.stderr,
        )
        return 128 + getattr(err, "signum", 2)
    for name, p in results["parameters"].items():
        lo, hi = p["interval_95"]
        truth = results.get("truth", {}).get(name)
        extra = f" (truth {truth:.4g})" if truth is not None else ""
        print(
            f"jdem: {name} = {p['value']:.4g}, 95 % [{lo:.4g}, {hi:.4g}], "
            f"{p['identifiability']}{extra}"
        )
    for d in results["directions"]:
        combo = " ".join(f"{c:+.2f} {n}" for n, c in d["combination"].items())
        sigma = "flat" if d["sigma_log"] is None else f"sigma {d['sigma_log']:.3g}"
        if d["sigma_log"] is not None and d.get("information_se") is not None:
            sigma += f" (information {d['information']:.3g} ± {d['information_se']:.2g})"
        print(f"jdem: direction (log values) {combo}: {sigma}")
    print(
        f"jdem: loss {results['loss']:.5g} (reduced chi^2 {results['reduced_chi2']:.3g}) after "
        f"{results['cost_forward_runs']:.1f} forward-run equivalents; wrote {out}, "
        f"{Path(out).with_suffix('.json')}, {Path(out).with_suffix('.png')}"
    )
    if results.get("uncertainty_warning"):
        print(f"jdem: warning: {results['uncertainty_warning']}", file=sys.stderr)
    return 0


def _trust(spec, out):
    import json

    from jdem.calibrate import trust
    from jdem.calibrate.fit import build_problem, make_estimator

    problem, _ = build_problem(spec)
    theta = spec.space.theta0
    problem.measure_unit(theta)
    if spec.method["estimator"] == "smoothed" or spec.method["optimizer"] == "cma-es":
        from jdem.calibrate.estimators import AutoDiff

        estimator = AutoDiff("forward", spec.method["window"])
    else:
        estimator = make_estimator(spec.method, spec.space.size)
    report = trust.trust_check(problem, theta, estimator)
    print(report.summary(spec.space.names))
    path = Path(out).with_suffix(".trust.json")
    path.write_text(json.dumps(report.as_dict(spec.space.names), indent=1) + "\n")
    print(f"jdem: wrote {path}")
    return 0


def _devices_option(p):
    from jdem.members import ENSEMBLE_DEVICES

    p.add_argument(
        "--devices",
        type=positive(int),
        help="CPU devices the ensemble members are spread over (default: JDEM_CPU_DEVICES, "
        f"else {ENSEMBLE_DEVICES})",
    )


def _add_calibration_commands(sub):
    p = sub.add_parser("synth", help="synthetic measurements of a scene at known parameters")
    p.add_argument("scene", help="shipped scene name or path to a .toml file")
    p.add_argument("-o", "--output", required=True, help="measured-data HDF5 file to write")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scene overrides; coefficients set here are the stored truth",
    )
    p.add_argument(
        "--observables",
        default="captured_fraction,outflow_volume,water_front",
        help="comma-separated time series (jdem.measured.OBSERVABLES)",
    )
    p.add_argument("--every", type=positive(float), default=0.02, help="sampling interval [s]")
    p.add_argument("--deposit-times", help="comma-separated times of deposit profiles [s]")
    p.add_argument(
        "--members", type=positive(int), default=8, help="packings for the spread (sigma)"
    )
    p.add_argument("--packing", type=int, default=100, help="the held-out packing measured")
    p.add_argument("--noise", type=float, default=0.01, help="relative measurement noise")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise")
    _devices_option(p)
    p.set_defaults(fn=_synth)
    p = sub.add_parser("calibrate", help="fit coefficients to measured profiles (FIT.toml)")
    p.add_argument("fit", help="fit specification (docs/CALIBRATION.md)")
    p.add_argument("-o", "--output", help="fit file (HDF5; default runs/FIT.h5)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted fit")
    p.add_argument(
        "--report",
        action="store_true",
        help="do not optimise: redo the uncertainty, profiles, JSON and figure at the last "
        "iteration stored in the fit file",
    )
    p.add_argument(
        "--trust",
        action="store_true",
        help="only run the trust check at the start point (forward mode, the fit's "
        "window) and write FIT.trust.json",
    )
    _devices_option(p)
    p.set_defaults(fn=_calibrate)


if __name__ == "__main__":
    sys.exit(main())
