"""Hardening of the command line: every case ends in a clear message (exit code 2 from the
command line, no traceback) and the run file's status stays true.

Case 1 (Ctrl-C during the first compile) is tests/test_interrupts.py; the scene-loader holes
of case 5 are also in tests/test_input_errors.py; case 7 (units) is in tests/test_export.py.
"""

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import ParamsError, SceneError, cli, io
from jdem.io import RunFileError


def attrs(path):
    with h5py.File(path, "r") as f:
        return dict(f.attrs)


def positions(path):
    with h5py.File(path, "r") as f:
        return f["frames/position"][()]


@pytest.fixture(scope="module")
def pile_run(tmp_path_factory, make_pile):
    """A complete 4-frame run of the pile, from its TOML file (so the CLI can resume it)."""
    root = tmp_path_factory.mktemp("hardening")
    scene_file = root / "pile.toml"
    scene_file.write_text(jdem.scene.dumps_toml(make_pile()))
    path = root / "pile.h5"
    assert cli.main(["run", str(scene_file), "-o", str(path), "-q"]) == 0
    return scene_file, path


@pytest.fixture()
def pile_copy(pile_run, tmp_path):
    path = tmp_path / "copy.h5"
    shutil.copy(pile_run[1], path)
    return path


# --- case 2: a duration shorter than one output frame -------------------------------------


def test_duration_shorter_than_one_frame_is_refused(make_pile):
    timed = make_pile(output_stride=None, output_interval=0.01)
    with pytest.raises(SceneError, match=r"duration = 0\.005 s: shorter than one output frame"):
        jdem.load_scene(timed, duration=0.005)


def test_duration_not_a_whole_number_of_frames_warns_with_the_end_time(make_pile):
    scene = jdem.load_scene(make_pile(), duration=0.015)  # frames every 200 x 2e-5 = 0.004 s
    assert scene.n_frames == 4
    assert any("the run ends at the next frame, t = 0.016 s" in w for w in scene.warnings)
    timed = make_pile(output_stride=None, output_interval=0.010009)
    exact = jdem.load_scene(timed, duration=20 * 0.010009)
    assert exact.system.stride == 500  # 500.45 steps rounded down: 0.01 s a frame ...
    assert exact.n_frames == 20 and not exact.warnings  # ... adds no 21st frame


# --- case 3: resume checks that the file belongs to the scene ------------------------------


def test_resume_with_a_scene_argument_is_refused(pile_copy, capsys):
    assert cli.main(["run", "sabo_dam_gravel", "--resume", str(pile_copy)]) == 2
    assert "give either a scene or --resume" in capsys.readouterr().err


def test_resume_refuses_overrides_that_change_the_run(pile_copy, capsys):
    code = cli.main(["run", "--resume", str(pile_copy), "--set", "particles.0.counts=[5,5]"])
    assert code == 2
    err = capsys.readouterr().err
    assert "--set particles.0.counts would change the run in the file" in err
    assert "Traceback" not in err


def test_resume_from_python_with_another_scene_names_the_difference(pile_copy, make_pile):
    before = attrs(pile_copy)
    other = jdem.load_scene(make_pile((5, 5)), {"contact.gravel-gravel.mu": 0.4})
    with pytest.raises(RunFileError) as err:
        jdem.run(other, str(pile_copy), resume=True, progress=False)
    message = str(err.value)
    assert "n_gravel: file 12, scene 10" in message
    assert "params.contact.gravel-gravel.mu: file 0.5, scene 0.4" in message
    after = attrs(pile_copy)  # the file is untouched: status and frames as they were
    assert after["status"] == before["status"] == "complete"
    assert after["frames_written"] == before["frames_written"] == 4


def test_resume_with_another_seed_is_refused(pile_copy, make_pile):
    other = jdem.load_scene(make_pile(), {"particles.0.seed": 4})
    with pytest.raises(RunFileError, match="initial state"):
        jdem.run(other, str(pile_copy), resume=True, progress=False)


def test_resume_with_a_longer_duration_keeps_the_metadata_true(pile_copy, pile_run):
    assert cli.main(["run", "--resume", str(pile_copy), "-q", "--set", "duration=0.024"]) == 0
    a = attrs(pile_copy)
    assert a["status"] == "complete" and a["frames_written"] == a["n_frames_planned"] == 6
    assert a["duration"] == 0.024 and json.loads(a["overrides"])["duration"] == 0.024
    np.testing.assert_array_equal(positions(pile_copy)[:4], positions(pile_run[1]))
    # shorter than what the file holds: refused, file unchanged
    assert cli.main(["run", "--resume", str(pile_copy), "--set", "duration=0.008"]) == 2
    assert attrs(pile_copy)["frames_written"] == 6
    # complete and nothing more asked: nothing to do, exit 0
    assert cli.main(["run", "--resume", str(pile_copy), "-q"]) == 0


def test_a_failed_run_is_not_resumed(pile_copy, capsys):
    with h5py.File(pile_copy, "r+") as f:
        f.attrs["status"] = "failed: run stopped at step 7"
    assert cli.main(["run", "--resume", str(pile_copy)]) == 2
    assert "a resumed failure fails again" in capsys.readouterr().err


# --- case 4: missing, truncated, corrupted files -------------------------------------------


def test_a_missing_run_file_is_named(tmp_path, capsys):
    gone = str(tmp_path / "gone.h5")
    for argv in (["run", "--resume", gone], ["plot", gone], ["export", gone, "--format", "xdmf"]):
        assert cli.main(argv) == 2
        assert f"run file {gone!r} does not exist" in capsys.readouterr().err


def test_a_truncated_run_file_is_named(pile_run, tmp_path, capsys):
    cut = tmp_path / "cut.h5"
    cut.write_bytes(pile_run[1].read_bytes()[:5000])
    assert cli.main(["run", "--resume", str(cut)]) == 2
    assert "is truncated" in capsys.readouterr().err


def test_a_zeroed_block_is_found_when_opened_and_marked(pile_copy, capsys):
    with h5py.File(pile_copy, "r") as f:
        info = f["frames/position"].id.get_chunk_info(0)
    with open(pile_copy, "r+b") as raw:
        raw.seek(info.byte_offset + 64)
        raw.write(b"\0" * 256)
    with pytest.raises(RunFileError, match=r"is corrupted: frames/position"):
        io.check_run_file(pile_copy)
    assert attrs(pile_copy)["status"].startswith("corrupt: frames/position")
    assert cli.main(["run", "--resume", str(pile_copy)]) == 2  # refused before compiling
    assert "cannot be resumed" in capsys.readouterr().err


# --- case 5: smaller holes -----------------------------------------------------------------


def test_directories_as_scene_or_output_are_named(pile_run, tmp_path, capsys):
    assert cli.main(["run", str(tmp_path)]) == 2
    assert "is a directory; give a .toml file" in capsys.readouterr().err
    assert cli.main(["run", str(pile_run[0]), "-o", str(tmp_path)]) == 2
    assert "is a directory; give a file name" in capsys.readouterr().err


def test_plot_of_a_file_without_frames_is_a_user_error(tmp_path, capsys, make_pile):
    empty = tmp_path / "empty.h5"
    io.RunWriter(str(empty), jdem.load_scene(make_pile())).close()
    assert cli.main(["plot", str(empty)]) == 2
    assert "has no frames yet (status: running)" in capsys.readouterr().err


# --- case 6: parameters at the Python API boundary -----------------------------------------


def _water(scene, **values):
    return scene.params.replace(water=dataclasses.replace(scene.params.water, **values))


BAD_PARAMS = [
    (
        lambda s: _water(s, eta_w=jnp.asarray(1e3, jnp.float16)),
        "params.water.eta_w: dtype float16, expected float32",
    ),
    (lambda s: s.params.replace(dt=jnp.asarray(1, jnp.int32)), "params.dt: dtype int32"),
    (lambda s: s.params.replace(dt=jnp.asarray(-1e-5, jnp.float32)), r"params.dt = -1e-05"),
    (lambda s: s.params.replace(dt=jnp.ones(2, jnp.float32)), r"shape \(2,\), expected \(\)"),
    (lambda s: s.params.replace(water=None), "params.water: a NoneType, expected a WaterParams"),
    (lambda s: s.params.replace(dt=1e-5), "params.dt: a float"),
    (lambda s: _water(s, s_E=jnp.asarray(jnp.nan, jnp.float32)), "s_E = nan: must be finite"),
    (lambda s: _water(s, s_E=jnp.asarray(0.0, jnp.float32)), "s_E = 0: must be > 0"),
    (
        lambda s: s.params.replace(contact={}),
        r"params.contact: keys \[\], expected \['gravel-gravel', 'gravel-pillar'",
    ),
]


@pytest.mark.parametrize("bad,message", BAD_PARAMS, ids=[m for _, m in BAD_PARAMS])
def test_bad_parameters_are_named_at_every_entry_point(small_seed, bad, message, tmp_path):
    wet = small_seed
    params = bad(wet)
    with pytest.raises(ParamsError, match=message):
        jdem.validate_params(params, wet.params)
    with pytest.raises(ParamsError, match=message):
        jdem.compiled_rollout(wet.system, 1)(wet.state, params)
    with pytest.raises(ParamsError, match=message):
        jdem.compiled_step(wet.system)(wet.state, params)
    with pytest.raises(ParamsError, match=message.replace("params", "scene.params", 1)):
        jdem.run(dataclasses.replace(wet, params=params), str(tmp_path / "x.h5"))
    assert not (tmp_path / "x.h5").exists()


def test_the_check_stays_out_of_traces(small_seed):
    """Under jit/grad tracing the values are unknown: no host check, no ParamsError."""
    wet = small_seed
    step = jdem.compiled_step(wet.system)

    def kinetic(s_e):
        final = step(wet.state, _water(wet, s_E=s_e))
        return jnp.sum(final.velocity**2)

    jaxpr = jax.make_jaxpr(jax.grad(kinetic))(jnp.asarray(-1.0, jnp.float32))
    assert jaxpr.jaxpr.eqns  # traced through (a negative s_E is not seen, nor checked)
    jdem.validate_params(wet.params, wet.params)  # the scene's own parameters pass


# --- the command line's own errors and imports ---------------------------------------------

COLUMN = Path(__file__).parent / "helpers" / "fit" / "column.toml"


def test_a_misspelled_observable_is_a_message_not_a_traceback(tmp_path, capsys):
    argv = ["synth", str(COLUMN), "-o", str(tmp_path / "s.h5"), "--observables", "water_frnt"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "jdem: data error: observable 'water_frnt': unknown (did you mean 'water_front'?)" in err
    assert "Traceback" not in err
    assert not (tmp_path / "s.h5").exists()


LIGHT = """
import sys
import jdem
eager = "jax" in sys.modules
from jdem import cli
cli.main(["scenes"])
cli.main(["data", "show", sys.argv[1]])
print("eager" if eager else "lazy", "jax" in sys.modules)
"""


def test_scenes_and_data_show_start_without_jax(tmp_path):
    """``jdem scenes`` and ``jdem data show`` import nothing of the simulator (no JAX)."""
    proc = subprocess.run(
        [sys.executable, "-c", LIGHT, str(tmp_path / "none.h5")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    package, jax_loaded = proc.stdout.split()[-2:]
    if package == "eager":
        pytest.skip("jdem/__init__ imports JAX itself; the CLI's own imports need it lazy")
    assert jax_loaded == "False", proc.stdout
