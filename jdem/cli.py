"""Command line: ``jdem run | plot | export | scenes | data | synth | calibrate | design``.

Exit status, the same for every command:

  0      done (or nothing to do: a complete run resumed without a longer duration)
  1      a file could not be read or written (disk full, quota, permission, I/O error); the
         message names the file and the reason, and what was flushed before stays readable
  2      bad input: the command line, a scene, data or fit file, a parameter, an output that is
         refused (it exists without --force/--resume, is an input of the command, or another
         jdem process is writing it), or a run that became unphysical
  128+N  stopped by signal N (130: Ctrl-C, 143: SIGTERM), at a safe point; the message says
         whether a resumable file was left and how to continue it

No user input ends in a traceback (:func:`_guarded`). Commands that compile (run, synth,
calibrate, design) and export (which writes into the run file) defer Ctrl-C from their first
moment (:mod:`jdem.interrupts`); the others stop at once. Every output is checked, locked and
written through :mod:`jdem.outputs`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


class UsageError(ValueError):
    """The command line itself is wrong (exit code 2)."""


def _number(kind, minimum=0, strict=True):
    """argparse type: a ``kind`` (int or float) above ``minimum`` (or at least it)."""

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text}: not a number") from None
        if not (value > minimum if strict else value >= minimum):
            raise argparse.ArgumentTypeError(f"{text}: must be {'>' if strict else '>='} {minimum}")
        return value

    return parse


def positive(kind):
    """argparse type: a ``kind`` (int or float) greater than 0."""
    return _number(kind)


def _inputs(**paths) -> dict:
    """{what: path} of a command's inputs, for :func:`jdem.outputs.check_output`."""
    return {what.replace("_", " "): path for what, path in paths.items() if path}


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
    from jdem import outputs

    out = args.output or f"runs/{scene.name}.h5"
    outputs.check_output(
        out,
        inputs=_inputs(scene_file=args.scene),
        force=args.force,
        continue_with=(f"--resume {out} (without a scene) to continue it"),
    )
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    return out


def _write_failed(err, resumable: bool, kept: str, resume_command: str) -> int:
    """Say that writing failed, what was kept and how to continue; return exit status 1."""
    if resumable:
        then = f"{kept} are kept: make room, then continue with `{resume_command}`"
    else:
        then = "nothing was written"
    print(f"jdem: error: {err}; {then}", file=sys.stderr)
    return 1


def _stopped(err, out: str, resumable: bool, kept: str, resume_command: str) -> int:
    """Say how an interrupted command left its output ``out``; return 128 + the signal.

    ``resumable``: a file that the command can continue exists at ``out``."""
    if resumable:
        message = f"interrupted; {kept} are in {out}; continue with `{resume_command}`"
    else:
        message = f"interrupted before anything was written to {out}; nothing to resume"
    print(f"jdem: {message}", file=sys.stderr)
    return 128 + getattr(err, "signum", 2)


def _run(args):
    from jdem import outputs
    from jdem.checked import ListOverflowError
    from jdem.runner import SimulationError, run
    from jdem.scene import load_scene, parse_override

    stop = args.stop
    if args.resume and args.output:
        raise UsageError(
            f"give -o {args.output} or --resume {args.resume}, not both: a resumed run "
            f"continues in its own file"
        )
    overrides = dict(parse_override(item) for item in args.set)
    if args.resume:
        if args.force:
            raise UsageError("--force replaces a file, --resume continues one: give one")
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
    resume = f"jdem run --resume {out}"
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
        resumable = bool(stop.output)
        return _stopped(err, out, resumable, "frames so far", resume)
    except outputs.WriteFailed as err:
        return _write_failed(err, bool(stop.output), "the frames flushed before it", resume)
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
    for path in plot_run(args.run, args.out, times, animation=args.animate, force=args.force):
        print(f"jdem: wrote {path}")
    return 0


def _export(args):
    from jdem.export import FORMATS

    path = FORMATS[args.format](args.run, args.output, force=args.force)
    print(f"jdem: wrote {path}")
    return 0


def _shipped_scenes() -> list[str]:
    """Names of the shipped scene files (read without importing the simulator)."""
    from importlib import resources

    folder = resources.files("jdem.scenes")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _scenes(args):
    if not args.copy:
        print("\n".join(_shipped_scenes()))
        return 0
    from importlib import resources

    from jdem import outputs

    name, dest = args.copy
    if name not in _shipped_scenes():
        shipped = ", ".join(_shipped_scenes())
        raise UsageError(f"--copy {name}: not a shipped scene; shipped: {shipped}")
    outputs.check_output(dest, force=args.force, continue_with=None)
    text = (resources.files("jdem.scenes") / f"{name}.toml").read_text()
    outputs.replace_atomically(dest, lambda tmp: Path(tmp).write_text(text))
    print(f"jdem: wrote {dest} (the shipped scene {name!r}); run it with `jdem run {dest}`")
    return 0


_SIGMAS = {"sigma_column", "sigma"}

DATA_IMPORT_HELP = """\
Each --id begins a series; the series options after it (up to the next --id) are its own, and
those given before the first --id are shared by every series. Several CSV files are repeat
runs of one experiment, sampled at the same times: each series is then their mean, and its sigma
their sample standard deviation (in quadrature with --sigma or --sigma-column, if given).
Another process writing the same file (another import) is waited for up to {wait:g} s.

example: two series of three repeat runs, up to 2 s:
  jdem data import run1.csv run2.csv run3.csv -o flume.h5 --source "flume B, gauge U2" \\
      --coordinate-column t --coordinate-units ms --until 2 \\
      --id water_front --observable water_front --value-column front --units mm \\
      --id force --observable pillar_force_x --value-column F --units N --sigma 0.05
"""


def _place(text):
    """argparse type of --at: one number, or two separated by a comma (a size class)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text}: expected X or D_MIN,D_MAX [m]") from None
    if len(values) > 2:
        raise argparse.ArgumentTypeError(f"{text}: expected X or D_MIN,D_MAX [m]")
    return values[0] if len(values) == 1 else tuple(values)


class _SeriesOption(argparse.Action):
    """A series option, kept in ``namespace.series``: [shared options, one dict per --id]."""

    def __call__(self, parser, namespace, values, option_string=None):
        groups = namespace.series = namespace.series or [{}]
        key = self.option_strings[-1].lstrip("-").replace("-", "_")
        if key == "id":
            groups.append({"id": values})
            return
        where = f"series {groups[-1]['id']!r}" if "id" in groups[-1] else "the shared options"
        if key in groups[-1]:
            parser.error(f"{option_string} given twice for {where}")
        if key in _SIGMAS and _SIGMAS & groups[-1].keys():
            parser.error(f"give either --sigma-column or --sigma for {where}, not both")
        groups[-1][key] = values


def _series_specs(groups, n_csv: int) -> list[dict]:
    """The options of each series: its own over the shared ones (its sigma replaces theirs)."""
    shared, *own = groups
    specs = []
    for spec in own:
        drop = _SIGMAS if _SIGMAS & spec.keys() else set()
        merged = {k: v for k, v in shared.items() if k not in drop} | spec
        needed = ["observable", "coordinate_column", "value_column", "units", "coordinate_units"]
        missing = [f"--{k.replace('_', '-')}" for k in needed if k not in merged]
        if n_csv == 1 and not _SIGMAS & merged.keys():
            missing.append("--sigma-column or --sigma (or several CSVs of repeat runs)")
        if missing:
            raise UsageError(f"series {spec['id']!r}: give {', '.join(missing)}")
        if spec["id"] in [s["id"] for s in specs]:
            raise UsageError(f"--id {spec['id']} given twice; each series needs its own id")
        specs.append(merged)
    return specs


def _data_import(args):
    from jdem.data import import_runs, updating

    _check_data_output(args)  # before any work, and again under the lock
    specs = _series_specs(args.series, len(args.csv))
    source = args.source or ""
    series = {spec.pop("id"): import_runs(args.csv, source=source, **spec) for spec in specs}
    with updating(args.output) as out:  # waits for another import's read-modify-write
        _check_data_output(args)
        _store_series(args, out, series)
    runs = f", mean of {len(args.csv)} runs" if len(args.csv) > 1 else ""
    for key, s in series.items():
        print(f"jdem: wrote series/{key} ({len(s)} points, {s.observable}{runs}) to {out}")
    return 0


def _check_data_output(args) -> None:
    """Check ``data import``'s output: none of its CSVs; if it exists, --append or --force."""
    from jdem import outputs

    several = len(args.csv) > 1
    inputs = {f"CSV file{f' of run {i}' if several else ''}": p for i, p in enumerate(args.csv, 1)}
    outputs.check_output(
        args.output,
        inputs=inputs,
        force=args.force or args.append,
        continue_with="--append to add a series",
    )


def _store_series(args, out: Path, series: dict) -> None:
    """Write ``series`` ({id: Series}) to a new file ``out``, or add them (``--append``)."""
    import dataclasses

    from jdem.data import DataError, MeasuredData, read_measured, write_measured

    if out.exists() and args.append:
        data = read_measured(out)
        taken = [key for key in series if key in data.series]
        if taken:
            raise DataError(f"{out}: series/{taken[0]} exists; choose another --id")
        changes = {"series": {**data.series, **series}}
        changes.update({k: getattr(args, k) for k in ("title", "notes") if getattr(args, k)})
        data = dataclasses.replace(data, **changes)
    else:
        if not args.source:
            raise DataError(f"{out}: a new data file needs --source (citation or lab/instrument)")
        data = MeasuredData(
            title=args.title or Path(args.csv[0]).stem,
            source=args.source,
            notes=args.notes or "",
            series=series,
        )
    write_measured(out, data)


def _data_show(args):
    from jdem.data import read_measured, summary

    data = read_measured(args.file)  # checked before anything is printed
    print(f"{args.file}:")
    print(summary(data, values=args.values))
    return 0


def _add_data_commands(sub):
    """``jdem data import | show``: measured data for calibration (docs/DATA.md)."""
    from jdem.data import OBSERVABLES, UNITS
    from jdem.data.hdf5 import LOCK_WAIT

    data = sub.add_parser("data", help="measured data for calibration: import CSV, show a file")
    cmds = data.add_subparsers(dest="data_command", required=True)
    p = cmds.add_parser(
        "import",
        help="add series from CSV files to a measured-data HDF5 file",
        description="Import series from the columns of CSV files into a measured-data file.",
        epilog=DATA_IMPORT_HELP.format(wait=LOCK_WAIT),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "csv",
        nargs="+",
        help="CSV file(s): a header line, then rows; '#' lines are comments; several: repeat runs",
    )
    p.add_argument("-o", "--output", required=True, help="measured-data HDF5 file to write")
    p.set_defaults(series=None)
    add = p.add_argument_group("series options (each --id begins a series: see below)")

    def option(*flags, **kwargs):
        add.add_argument(*flags, action=_SeriesOption, dest="series", **kwargs)

    option("--id", required=True, metavar="ID", help="begins a series: its id, e.g. water_front")
    option("--observable", choices=list(OBSERVABLES), metavar="OBS", help=", ".join(OBSERVABLES))
    option("--coordinate-column", metavar="COL", help="column of times or x positions")
    option("--value-column", metavar="COL", help="column of measured values")
    option("--sigma-column", metavar="COL", help="column of one-standard-deviation uncertainties")
    option("--sigma", type=float, metavar="S", help="one uncertainty for every point (in --units)")
    units = " ".join(UNITS).replace("%", "%%")
    option("--units", metavar="U", help=f"units of value and sigma: {units}")
    option("--coordinate-units", metavar="U", help="units of the coordinate: s, ms, m, mm, ... 1")
    option("--time", type=float, metavar="T", help="when a deposit profile was measured [s]")
    option(
        "--at",
        type=_place,
        metavar="X[,X]",
        help="where a located series was measured: the gauge (water_depth) or section "
        "(surface_velocity) x [m], or the size class d_min,d_max [m] (captured_volume)",
    )
    option(
        "--until",
        type=float,
        metavar="T",
        help="keep only the points at times <= T [s] (dimensionless: in its units)",
    )
    option(
        "--value-scale", metavar="F", help="dimensionless value: formula of its SI factor, e.g. L"
    )
    option("--coordinate-scale", metavar="F", help="dimensionless coordinate: e.g. 'sqrt(L/(2*g))'")
    p.add_argument("--source", help="citation or lab/instrument (required for a new file)")
    p.add_argument("--title", help="one-line title of the file (default: the first CSV's name)")
    p.add_argument("--notes", help="free text: conditions, how sigma was chosen")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--append", action="store_true", help="add the series to an existing file")
    group.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(fn=_data_import)
    p = cmds.add_parser("show", help="summarise a measured-data file")
    p.add_argument("file", help="measured-data HDF5 file")
    p.add_argument("--values", action="store_true", help="also print every point")
    p.set_defaults(fn=_data_show)


def _parser() -> argparse.ArgumentParser:
    parts = __doc__.split("\n\n")
    parser = argparse.ArgumentParser(
        prog="jdem",
        description=parts[0],
        epilog="\n\n".join(parts[1:3]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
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
    p.add_argument("--resume", metavar="RUN.h5", help="continue an interrupted run in its file")
    _force_option(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(fn=_run, defer=True)
    p = sub.add_parser("plot", help="draw snapshots, profiles and an animation of a run")
    p.add_argument("run", help="HDF5 run file")
    p.add_argument("--times", help="comma-separated snapshot times [s] (default: 6 even)")
    p.add_argument("--out", help="output folder (default: next to the run file)")
    p.add_argument("--animate", action="store_true", help="also write an animation (GIF/MP4)")
    _force_option(p, "replace pictures that exist")
    p.set_defaults(fn=_plot)
    p = sub.add_parser("export", help="write a run as XDMF (ParaView) or a LAMMPS dump (OVITO)")
    p.add_argument("run", help="HDF5 run file")
    p.add_argument("--format", required=True, choices=("xdmf", "lammps-dump"))
    p.add_argument("-o", "--output", help="output file (default: beside the run, .xdmf / .dump)")
    _force_option(p)
    p.set_defaults(fn=_export, defer=True)  # xdmf writes its frame views into the run file
    p = sub.add_parser("scenes", help="list the shipped scenes, or copy one to edit it")
    p.add_argument(
        "--copy", nargs=2, metavar=("NAME", "FILE"), help="write the shipped scene NAME to FILE"
    )
    _force_option(p)
    p.set_defaults(fn=_scenes)
    _add_data_commands(sub)
    _add_calibration_commands(sub)
    return parser


def _force_option(p, what="replace an existing output file"):
    p.add_argument("--force", action="store_true", help=what)


def main(argv=None) -> int:
    """The ``jdem`` command; returns its exit status (module doc)."""
    return _guarded(_parser().parse_args(argv))


def _deferring(args) -> int:
    """Run a command that compiles or writes a run file under the interrupt policy, from its
    first moment (before JAX is imported)."""
    from jdem import interrupts

    with interrupts.deferred() as stop:
        args.stop = stop
        interrupts.event("start")
        from jdem import compile_cache

        compile_cache.enable()
        interrupts.event("imported")
        return args.fn(args)


def _guarded(args) -> int:
    """Run a subcommand: every user error ends in one message and its exit status (module
    doc), never a traceback."""
    from jdem.outputs import OutputError, WriteFailed, reason

    args.stop = None
    try:
        return _deferring(args) if getattr(args, "defer", False) else args.fn(args)
    except KeyboardInterrupt as err:
        stop, said = args.stop, ""
        if stop is not None:
            said = f" after writing {stop.output}" if stop.output else "; nothing was written"
        print(f"jdem: interrupted{said}", file=sys.stderr)
        return 128 + getattr(err, "signum", 2)
    except WriteFailed as err:
        print(f"jdem: error: {err}; what was flushed before it is kept", file=sys.stderr)
        return 1
    except OutputError as err:
        print(f"jdem: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        where = f"{err.filename}: " if err.filename else ""
        print(f"jdem: error: {where}{reason(err)}", file=sys.stderr)
        return 1
    except (ValueError, RuntimeError) as err:
        print(f"jdem: {_kind(err)}: {err}", file=sys.stderr)
        return 2


PREFIXES = {
    "jdem.schema.SceneError": "scene error",
    "jdem.data.errors.DataError": "data error",
    "jdem.calibrate.spec.FitError": "fit error",
    "jdem.calibrate.space.SpaceError": "fit error",
}
"""Message prefixes of jdem's user errors (by class path: the boundary imports none of them);
every other error is "error"."""


def _kind(err) -> str:
    """The message prefix of a user error (:data:`PREFIXES`)."""
    for cls in type(err).__mro__:
        said = PREFIXES.get(f"{cls.__module__}.{cls.__qualname__}")
        if said:
            return said
    return "error"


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
    from jdem import outputs

    out = args.output
    inputs = _inputs(scene_file=args.scene)
    outputs.check_output(out, inputs=inputs, force=args.force, continue_with=None)
    with outputs.lock(out):
        return _synthesize(args, out)


def _synthesize(args, out):
    from jdem import interrupts
    from jdem.calibrate import synth
    from jdem.data import summary, write_measured
    from jdem.scene import load_scene, parse_override

    _use_devices(args)
    overrides = dict(parse_override(item) for item in args.set)
    scene = load_scene(args.scene, overrides)
    deposit = [float(t) for t in args.deposit_times.split(",")] if args.deposit_times else []
    names = args.observables.split(",")
    if deposit and "deposit_height" not in names:
        names.append("deposit_height")
    series = synth.template(scene, names, args.every, deposit)
    args.stop.check()  # a safe point: nothing is compiled or written yet
    interrupts.watch_compiles()
    args.stop.at("the synthetic runs")
    data = synth.synthesize(
        args.scene, overrides, series, args.members, args.packing, args.noise, args.seed
    )
    args.stop.check()  # a safe point: before the file is written
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    args.stop.at(f"the write of {out}")
    write_measured(out, data)
    interrupts.note_output(out)
    print(summary(data))
    print(f"jdem: wrote {out}")
    return 0


def _calibrate(args):
    from jdem import interrupts, outputs
    from jdem.calibrate.fit import run_fit
    from jdem.calibrate.spec import FitError, load_fit

    _use_devices(args)
    spec = load_fit(args.fit)
    if args.evaluate:
        return _evaluate(args, spec)
    if args.fit_file is not None:
        raise UsageError(f"--fit-file {args.fit_file}: it is read only with --evaluate")
    if args.fresh is not None:
        raise UsageError(f"--fresh {args.fresh}: it is read only with --evaluate")
    out = args.output or str(Path("runs") / (Path(args.fit).stem + ".h5"))
    if (args.resume or args.report) and not Path(out).is_file():
        raise FitError(f"the fit file {out} does not exist (give it with -o)")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    if args.trust:
        return _trust(spec, out)
    inputs = _fit_inputs(args, spec)
    continuing = args.resume or args.report
    outputs.check_output(out, inputs=inputs, force=args.force, resume=continuing)
    again = "--report" if args.report else "--resume"
    args.stop.at("the current compile, iteration or packing")
    interrupts.watch_compiles()
    try:
        with outputs.lock(out):  # from the resume check to the last write
            results = run_fit(
                spec, out, resume=args.resume, report_only=args.report, max_time=args.max_time
            )
    except KeyboardInterrupt as err:
        resumable = bool(args.stop.output) or continuing
        kept = "the iterations (and packings of the uncertainty) so far"
        return _stopped(err, out, resumable, kept, f"jdem calibrate {args.fit} -o {out} {again}")
    except outputs.WriteFailed as err:
        resumable = bool(args.stop.output) or continuing
        kept = "the iterations flushed before it"
        command = f"jdem calibrate {args.fit} -o {out} {again}"
        return _write_failed(err, resumable, kept, command)
    for name, p in results["parameters"].items():
        truth = results.get("truth", {}).get(name)
        extra = f" (truth {truth:.4g})" if truth is not None else ""
        bound = [
            f", {s} bound {p[s + '_bound']:.4g}" for s in ("upper", "lower") if s + "_bound" in p
        ]
        where = (
            f", 95 % [{p['interval_95'][0]:.4g}, {p['interval_95'][1]:.4g}]"
            if p["identified"]
            else ""
        )
        print(
            f"jdem: {name} = {p['value']:.4g}{where}, {p['identifiability']}{''.join(bound)}{extra}"
        )
    for d in results["directions"]:
        combo = " ".join(f"{c:+.2f} {n}" for n, c in d["combination"].items())
        sigma = d["status"] if d["sigma_log"] is None else f"sigma {d['sigma_log']:.3g}"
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


def _fit_inputs(args, spec) -> dict:
    """{what: path} of everything a fit reads: the fit file, each experiment's data and scene."""
    inputs = _inputs(fit_file=args.fit)
    for e in spec.experiments:
        inputs[f"data file of experiment {e.name!r}"] = e.data
        if isinstance(e.scene, (str, Path)):
            inputs[f"scene file of experiment {e.name!r}"] = e.scene
    return inputs


def _evaluate(args, spec):
    """``jdem calibrate FIT.toml --evaluate POINTS.csv``: the fit's loss, residuals and
    predictions at each point (jdem.calibrate.evaluate)."""
    from jdem import interrupts, outputs
    from jdem.calibrate import evaluate
    from jdem.calibrate.fit import check_resume, input_fingerprints

    other = [f"--{k.replace('_', '-')}" for k in ("resume", "report", "trust") if getattr(args, k)]
    if args.max_time is not None:
        other.append("--max-time")
    if other:
        raise UsageError(f"--evaluate runs no fit: leave out {', '.join(other)}")
    out = Path(args.output or Path("runs") / (Path(args.fit).stem + ".evaluate.csv"))
    if out.suffix not in evaluate.SUFFIXES:
        raise UsageError(f"-o {out}: the evaluation table is .csv or .h5")
    inputs = {**_fit_inputs(args, spec), "points file": args.evaluate}
    outputs.check_output(out, inputs=inputs, force=args.force, continue_with=None)
    values = evaluate.read_points(args.evaluate, spec.space)  # before anything is compiled
    fit_attrs = None
    if args.fit_file is not None:  # refused unless it is a fit of this file and these inputs
        fit_attrs = check_resume(spec, args.fit_file, report_only=True, how="--fit-file")
    out.parent.mkdir(parents=True, exist_ok=True)
    with outputs.lock(out):
        args.stop.check()
        interrupts.watch_compiles()
        args.stop.at("the current compile or batch of points")
        result = evaluate.evaluate(
            spec, values, stop=args.stop, fit_attrs=fit_attrs, fresh=args.fresh or 0
        )
        args.stop.check()  # a safe point: before anything is written
        args.stop.at(f"the write of {out}")
        fingerprints = input_fingerprints(spec)
        outputs.replace_atomically(out, lambda tmp: evaluate.write(tmp, spec, result, fingerprints))
    loss = list(result["loss"])
    best = loss.index(min(loss))
    first, number = result["packings"]
    which = f"fresh packings ({first}-{first + number - 1})" if args.fresh else "packings"
    print(
        f"jdem: {len(values)} points on {number} {which}; lowest loss "
        f"{loss[best]:.6g} at point {best + 1}; wrote {out}"
    )
    return 0


def _trust(spec, out):
    import json

    from jdem.calibrate import trust
    from jdem.calibrate.fit import build_problem, make_estimator, profile_width

    problem, _ = build_problem(spec, width=profile_width(spec.method, derivative=True))
    theta = spec.space.theta0
    problem.measure_unit(theta)
    if spec.method["estimator"] in ("smoothed", "auto") or spec.method["optimizer"] == "cma-es":
        from jdem.calibrate.estimators import AutoDiff

        estimator = AutoDiff("forward", spec.method["window"])
    else:
        estimator = make_estimator(spec.method, spec.space.size)
    report = trust.trust_check(problem, theta, estimator)
    print(report.summary(spec.space.names))
    from jdem import outputs

    path = Path(out).with_suffix(".trust.json")
    text = json.dumps(report.as_dict(spec.space.names), indent=1) + "\n"
    outputs.replace_atomically(path, lambda tmp: Path(tmp).write_text(text))
    print(f"jdem: wrote {path}")
    return 0


def _design(args):
    from jdem import outputs

    _use_devices(args)
    from jdem.calibrate.spec import load_fit

    spec = load_fit(args.fit)
    out = Path(args.output or Path("runs") / (Path(args.fit).stem + ".design.json"))
    inputs = {**_fit_inputs(args, spec), **_inputs(candidates_file=args.candidates)}
    png = out.with_suffix(".png")
    for path in (out, png):
        outputs.check_output(path, inputs=inputs, force=args.force, continue_with=None)
    out.parent.mkdir(parents=True, exist_ok=True)
    with outputs.lock(out):
        return _write_design(args, spec, out, png)


def _write_design(args, spec, out, png):
    import json

    from jdem import interrupts, outputs
    from jdem.calibrate import design
    from jdem.calibrate.fit import build_problem

    if args.candidates:
        try:
            text = Path(args.candidates).read_text()
        except (OSError, UnicodeDecodeError) as err:
            raise ValueError(f"--candidates {args.candidates}: cannot read ({err})") from None
        candidates = design.parse_candidates(text)
    else:
        candidates = None
    packings = max(spec.method["members"], spec.method["uncertainty_members"], 3)
    problem, _ = build_problem(spec, members=packings)
    if candidates is None:
        candidates = design.default_candidates(problem)
    design.check(problem, candidates)  # before anything is compiled
    print(f"jdem: {len(candidates)} candidate measurements beside the fit's own series")
    args.stop.check()
    interrupts.watch_compiles()
    args.stop.at("the current compile or member runs")
    theta = spec.space.theta0
    problem.measure_unit(theta)
    step = spec.method["uncertainty_step"] or 0.3  # the ensemble uncertainty's
    print(
        f"jdem: {packings} packings at the start and at +-{step:g} in theta along each "
        f"coefficient, for a fit on {spec.method['members']}"
    )
    report = design.design(problem, theta, candidates, step, fit_members=spec.method["members"])
    report["theta"] = dict(zip(spec.space.names, map(float, spec.space.values(theta)), strict=True))
    args.stop.check()  # a safe point: before anything is written
    args.stop.at(f"the write of {out}")
    text = json.dumps(report, indent=1) + "\n"
    outputs.replace_atomically(out, lambda tmp: Path(tmp).write_text(text))
    outputs.replace_atomically(png, lambda tmp: design.figure(report, tmp))
    interrupts.note_output(out)
    print(design.table(report))
    print(f"jdem: wrote {out}, {png}")
    return 0


def _devices_option(p):
    p.add_argument(
        "--devices",
        type=positive(int),
        help="CPU devices the ensemble members are spread over (default: JDEM_CPU_DEVICES, "
        "else one per CPU core: jdem.members.ENSEMBLE_DEVICES)",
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
        help="comma-separated time series (jdem.data.OBSERVABLES); a located one as NAME@PLACE: "
        "water_depth@0.075 (x [m] of the gauge), captured_volume@0.008:0.012 (a size class [m])",
    )
    p.add_argument("--every", type=positive(float), default=0.02, help="sampling interval [s]")
    p.add_argument("--deposit-times", help="comma-separated times of deposit profiles [s]")
    p.add_argument(
        "--members", type=positive(int), default=8, help="packings for the spread (sigma)"
    )
    p.add_argument("--packing", type=int, default=100, help="the held-out packing measured")
    p.add_argument(
        "--noise", type=_number(float, strict=False), default=0.01, help="relative noise (>= 0)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the noise")
    _force_option(p)
    _devices_option(p)
    p.set_defaults(fn=_synth, defer=True)
    p = sub.add_parser("calibrate", help="fit coefficients to measured profiles (FIT.toml)")
    p.add_argument("fit", help="fit specification (docs/FIT.md)")
    p.add_argument(
        "-o",
        "--output",
        help="fit file (HDF5; default runs/FIT.h5); with --evaluate the table written (.csv "
        "or .h5; default runs/FIT.evaluate.csv)",
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted fit")
    p.add_argument(
        "--report",
        action="store_true",
        help="do not optimise: redo the uncertainty, profiles, JSON and figure at the last "
        "iteration stored in the fit file",
    )
    p.add_argument(
        "--max-time",
        type=positive(float),
        metavar="SECONDS",
        help="wall-time budget of the fit, earlier sessions included: no iteration starts "
        "after it (beside method.budget)",
    )
    p.add_argument(
        "--trust",
        action="store_true",
        help="only run the trust check at the start point (forward mode, the fit's "
        "window) and write FIT.trust.json",
    )
    p.add_argument(
        "--evaluate",
        metavar="POINTS.csv",
        help="fit nothing: the loss, residuals and predictions of the fit (its packings, dt "
        "and weights) at each row of coefficient values of POINTS.csv (docs/FIT.md)",
    )
    p.add_argument(
        "--fit-file",
        metavar="FIT.h5",
        help="with --evaluate: run on the contact-list widths of this fit of FIT.toml, so that "
        "its points give the losses it logged (under chaos a float32 loss depends on them)",
    )
    p.add_argument(
        "--fresh",
        type=positive(int),
        metavar="M",
        help="with --evaluate: run on M packings the fit never ran (those of its ensemble "
        "uncertainty, after its own), with its residual weights",
    )
    _force_option(p, "replace an existing fit file (start the fit afresh)")
    _devices_option(p)
    p.set_defaults(fn=_calibrate, defer=True)
    p = sub.add_parser(
        "design",
        help="which added measurement would identify the coefficients a fit's data leave flat",
    )
    p.add_argument("fit", help="fit specification (docs/FIT.md): experiments and coefficients")
    p.add_argument(
        "--candidates",
        metavar="CANDIDATES.toml",
        help="[[candidate]] tables of measurements to consider (docs/FIT.md); default: the "
        "fit's own series and a set of lab measurements (docs/HOWTO_CALIBRATE.md)",
    )
    p.add_argument("-o", "--output", help="design report (JSON; default runs/FIT.design.json)")
    _force_option(p, "replace an existing design report and figure")
    _devices_option(p)
    p.set_defaults(fn=_design, defer=True)


if __name__ == "__main__":
    sys.exit(main())
