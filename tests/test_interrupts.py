"""Interrupts at any moment never crash a command and leave a resumable, truthful file.

Real subprocesses get real signals: SIGINT while the scene loads, at the first XLA compile,
inside a chunk, in the middle of an HDF5 write, SIGTERM inside a chunk. Then SIGINT at the
named points of :mod:`jdem.interrupts` (``JDEM_SIGNAL_AT``) of ``jdem run`` (the command's
first moment, after JAX is imported, the compile (the audited crash: a segfault or abort),
mid-chunk, while writing), ``jdem synth`` and ``jdem calibrate`` (at their compiles). Each must
end with exit code 128 + signal, no traceback, never be swallowed (exit 0), advise ``--resume``
only for a file that exists, and leave a file marked interrupted that resumes to the frames of
an uninterrupted run.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import jdem
from jdem import cli
from jdem.scene import dumps_toml

CHILD = Path(__file__).parent / "helpers" / "interrupt_child.py"
REPO = Path(jdem.__file__).resolve().parent.parent

POINTS = ("loading", "compile", "chunk", "hdf5", "term")
KEYS = ("time", "step", "position", "velocity", "omega", "wall_force")


TERMINAL_SIGNALS = (
    "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "signal.signal(signal.SIGTERM, signal.SIG_DFL); "
)
"""Child preamble: SIGINT and SIGTERM as a terminal gives them (a CI runner may ignore them)."""


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    return env


def _frames(path):
    with h5py.File(path, "r") as f:
        return {key: f["frames"][key][()] for key in KEYS}


def _status(path):
    with h5py.File(path, "r") as f:
        return str(f.attrs["status"]), int(f.attrs["frames_written"])


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory, make_pile):
    """Both children at once (in parallel), then an uninterrupted reference run."""
    root = tmp_path_factory.mktemp("interrupts")
    scene_file = root / "pile.toml"
    scene_file.write_text(dumps_toml(make_pile(duration=0.024)))
    child = subprocess.Popen(
        [sys.executable, str(CHILD), str(scene_file), str(root)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    out, err = child.communicate(timeout=300)
    assert child.returncode == 0, err  # the process itself did not crash
    codes = json.loads(out.strip().splitlines()[-1])
    reference = root / "reference.h5"
    jdem.run(jdem.load_scene(scene_file), str(reference), progress=False)
    return root, codes, _frames(reference)


@pytest.mark.parametrize("point", POINTS)
def test_a_signal_at_any_point_ends_cleanly_with_a_truthful_file(interrupted, point):
    root, codes, _ = interrupted
    err = (root / f"{point}.err").read_text()
    signum = signal.SIGTERM if point == "term" else signal.SIGINT
    assert codes[point] == 128 + signum, err
    assert "Traceback" not in err and "jdem: interrupt: stopping at the next safe point" in err
    path = root / f"{point}.h5"
    if point == "loading":
        assert "interrupted while loading the scene; nothing was written" in err
        assert not path.exists()
        return
    assert f"continue with `jdem run --resume {path}`" in err
    status, frames = _status(path)
    assert status == f"interrupted after {frames} frames; resumable: jdem run --resume FILE"
    assert frames == {"compile": 0, "chunk": 4, "term": 4, "hdf5": 2}[point]


@pytest.mark.parametrize("point", ("compile", "chunk", "hdf5", "term"))
def test_the_interrupted_file_resumes_to_the_uninterrupted_frames(interrupted, point):
    root, _, reference = interrupted
    path = root / f"{point}.h5"
    assert cli.main(["run", "--resume", str(path), "-q"]) == 0
    assert _status(path)[0] == "complete"
    frames = _frames(path)
    for key in KEYS:
        np.testing.assert_array_equal(frames[key], reference[key])


FIT_FILES = Path(__file__).parent / "helpers" / "fit"
IMPORT = ["--id", "front", "--observable", "water_front", "--coordinate-column", "t"]
IMPORT += ["--value-column", "x", "--sigma", "0.001", "--units", "m", "--coordinate-units", "s"]


def named_cases(root):
    """{case: (argv, JDEM_SIGNAL_AT, output)}: SIGINT at a named point of each command."""
    pile, fit = root / "pile.toml", root / "fit" / "fit.toml"
    cases = {
        f"run-{point.split(':')[0]}": (["run", str(pile)], point)
        for point in ("start", "imported", "compile", "chunk:2", "write:4")
    }
    cases["synth-compile"] = (
        ["synth", str(root / "fit" / "column.toml"), "--members", "2", "--every", "0.003"]
        + ["--observables", "water_front"],
        "compile",
    )
    cases["calibrate-compile"] = (["calibrate", str(fit)], "compile")
    cases["calibrate-write"] = (["calibrate", str(fit)], "write:2")  # the first iteration's
    return {
        name: (argv + ["-o", str(root / f"{name}.h5")], point, root / f"{name}.h5")
        for name, (argv, point) in cases.items()
    }


@pytest.fixture(scope="module")
def named(interrupted):
    """Every named case in its own process, three at a time: {case: (code, stderr, output)}."""
    root = interrupted[0]
    shutil.copytree(FIT_FILES, root / "fit")
    csv, data = root / "fit" / "front.csv", root / "fit" / "column.h5"
    assert cli.main(["data", "import", str(csv), "-o", str(data), *IMPORT, "--source", "x"]) == 0
    results, cases = {}, list(named_cases(root).items())
    for start in range(0, len(cases), 3):
        running = []
        for name, (argv, point, out) in cases[start : start + 3]:
            code = TERMINAL_SIGNALS + f"import sys, jdem.cli; sys.exit(jdem.cli.main({argv!r}))"
            env = {**_env(), "JDEM_SIGNAL_AT": point}
            proc = subprocess.Popen(
                [sys.executable, "-c", code],
                stderr=subprocess.PIPE,
                text=True,
                env=env,
                stdout=subprocess.DEVNULL,
            )
            running.append((name, proc, out))
        for name, proc, out in running:
            _, err = proc.communicate(timeout=600)
            results[name] = proc.returncode, err, out
    return results


@pytest.mark.parametrize("case", ["run-start", "run-imported"])
def test_ctrl_c_in_the_first_moments_is_not_swallowed(named, case):
    code, err, out = named[case]
    assert code == 130, err  # not 0: the command did not run on
    assert "Traceback" not in err
    assert "jdem: interrupt: stopping at the next safe point" in err
    assert "no file written yet" in err
    assert "interrupted while loading the scene; nothing was written" in err
    assert not out.exists()


@pytest.mark.parametrize(
    "case, waits_for, frames",
    [
        ("run-compile", "the compile", 0),
        ("run-chunk", "the chunk in progress and its write", 4),
        ("run-write", "the chunk in progress and its write", 4),
    ],
)
def test_ctrl_c_at_a_named_point_of_a_run_stops_there_and_resumes(
    interrupted, named, case, waits_for, frames
):
    code, err, out = named[case]
    assert code == 130, err  # not 139 (segfault) or 134 (abort)
    assert "Traceback" not in err
    assert f"stopping at the next safe point (after {waits_for}); {out} stays resumable" in err
    assert f"continue with `jdem run --resume {out}`" in err
    status, written = _status(out)
    assert status.startswith("interrupted after") and written == frames
    assert cli.main(["run", "--resume", str(out), "-q"]) == 0
    reference = interrupted[2]
    for key in KEYS:
        np.testing.assert_array_equal(_frames(out)[key], reference[key])


def test_ctrl_c_during_synth_compile_does_not_crash_and_writes_nothing(named):
    code, err, out = named["synth-compile"]
    assert code == 130, err
    assert "Traceback" not in err and "interrupted; nothing was written" in err
    assert not out.exists()


def test_ctrl_c_during_calibrate_compile_does_not_advise_resuming_a_missing_file(named):
    code, err, out = named["calibrate-compile"]
    assert code == 130, err
    assert "Traceback" not in err and "--resume" not in err
    assert f"interrupted before anything was written to {out}; nothing to resume" in err
    assert not out.exists()


def test_ctrl_c_while_a_fit_file_is_written_advises_resuming_it(named):
    code, err, out = named["calibrate-write"]
    assert code == 130, err
    assert "Traceback" not in err and f"{out} stays resumable" in err
    assert (
        f"continue with `jdem calibrate {out.parent / 'fit' / 'fit.toml'} -o {out} --resume`" in err
    )
    with h5py.File(out, "r") as f:
        assert f.attrs["status"] == "interrupted; continue with --resume"
        assert len(f["history/loss"]) == 1  # the iteration being written when the signal came
