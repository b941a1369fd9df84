"""Interrupts at any moment never crash ``jdem run`` and leave a resumable, truthful file.

Real subprocesses get real signals: SIGINT while the scene loads, at the first XLA compile,
inside a chunk, in the middle of an HDF5 write, SIGTERM inside a chunk, and SIGINT from
outside while the first compile runs (the audited crash: a segfault or abort). Each must end
with exit code 128 + signal, no traceback, and a file marked interrupted that resumes to the
frames of an uninterrupted run.
"""

import json
import os
import signal
import subprocess
import sys
import time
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
    outside = _signal_during_first_compile(scene_file, root / "outside.h5")
    out, err = child.communicate(timeout=300)
    assert child.returncode == 0, err  # the process itself did not crash
    codes = json.loads(out.strip().splitlines()[-1])
    reference = root / "reference.h5"
    jdem.run(jdem.load_scene(scene_file), str(reference), progress=False)
    return root, codes, outside, _frames(reference)


def _signal_during_first_compile(scene_file, out):
    """`jdem run` from outside: SIGINT 0.3 s after it announces its frames (it compiles)."""
    argv = ["jdem", "run", str(scene_file), "-o", str(out), "-q"]
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            TERMINAL_SIGNALS + f"import sys; sys.argv = {argv!r}; "
            "from jdem.cli import main; sys.exit(main())",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    lines = []
    for line in child.stdout:
        lines.append(line)
        if "frames of" in line:
            time.sleep(0.3)
            child.send_signal(signal.SIGINT)
            break
    out_rest, err = child.communicate(timeout=300)
    return child.returncode, "".join(lines) + out_rest, err


@pytest.mark.parametrize("point", POINTS)
def test_a_signal_at_any_point_ends_cleanly_with_a_truthful_file(interrupted, point):
    root, codes, _, _ = interrupted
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
    root, _, _, reference = interrupted
    path = root / f"{point}.h5"
    assert cli.main(["run", "--resume", str(path), "-q"]) == 0
    assert _status(path)[0] == "complete"
    frames = _frames(path)
    for key in KEYS:
        np.testing.assert_array_equal(frames[key], reference[key])


def test_ctrl_c_from_outside_during_the_first_compile_does_not_crash(interrupted):
    root, _, (returncode, out, err), reference = interrupted
    assert returncode == 130, err  # not 139 (segfault) or 134 (abort)
    assert "Traceback" not in err and "continue with `jdem run --resume" in err
    path = root / "outside.h5"
    status, frames = _status(path)
    assert status.startswith(f"interrupted after {frames} frames")
    assert cli.main(["run", "--resume", str(path), "-q"]) == 0
    np.testing.assert_array_equal(_frames(path)["position"], reference["position"])
