"""The host loop: overflow replay, resume, failure with flushed output, HDF5 layout, CLI."""

import dataclasses
import os
import subprocess
import sys

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
import jdem.neighbors
from jdem import cli, io, runner
from jdem.state import OVERFLOW


def frames(path):
    with h5py.File(path, "r") as f:
        return {k: f["frames"][k][()] for k in f["frames"]}


@pytest.fixture(scope="module")
def pile(make_pile):
    """24 spheres that collapse onto the bed (15 frames of 200 steps)."""
    return make_pile((12, 12), duration=0.06, neighbor=None)


@pytest.fixture(scope="module")
def ample(tmp_path_factory, pile):
    path = tmp_path_factory.mktemp("runs") / "ample.h5"
    scene = jdem.load_scene(pile, {"neighbor.capacity_multiplier": 4.0})
    result, final = runner.run(scene, str(path), progress=False)
    return path, result, scene, final


def test_overflow_replay_gives_the_trajectory_of_ample_capacity(ample, tmp_path, pile):
    path, result, _, _ = ample
    assert result.replays == 0
    small = jdem.load_scene(pile, {"neighbor.capacity_multiplier": 1.0, "neighbor.min_capacity": 1})
    res_small, _ = runner.run(small, str(tmp_path / "small.h5"), progress=False)
    assert res_small.replays >= 1  # the small lists really overflowed (the pile collapses)
    a, b = frames(path), frames(tmp_path / "small.h5")
    np.testing.assert_array_equal(a["position"], b["position"])  # bit for bit, float64
    # Velocities, spins and wall forces agree to the last bits only: XLA compiles the scanned
    # step for each list width and the near-cancelling sums of resting contacts (gravity
    # against contact forces) differ by ~1 ulp of the force (measured 1e-16 m/s, 1e-17 N).
    for key in ("velocity", "omega", "wall_force"):
        scale = np.max(np.abs(a[key]))
        np.testing.assert_allclose(b[key], a[key], rtol=0, atol=1e-12 * scale)


def test_a_run_gives_the_frames_of_the_rollout(ample):
    """The runner's chunks prime the step-0 forces by a zero-length pass of the step (one
    force evaluation per program); :func:`jdem.compiled_rollout` primes them beforehand with
    ``make_prime``. Same trajectory: a missing prime leaves gravity out of the first
    half-kick, 0.5 g dt = 1e-4 m/s in every velocity, a double one a second step."""
    path, _, scene, _ = ample
    _, rolled = jdem.compiled_rollout(scene.system, scene.n_frames)(scene.state, scene.params)
    run = frames(path)
    np.testing.assert_array_equal(run["step"], np.asarray(rolled.step))
    for key in ("position", "velocity", "omega", "wall_force"):
        # two programs (a while loop of steps against a checkpointed scan): bit for bit was
        # measured here; the bound allows XLA's reassociation of the resting-contact sums
        scale = np.max(np.abs(run[key]))
        np.testing.assert_allclose(
            run[key], np.asarray(getattr(rolled, key)), rtol=0, atol=1e-12 * scale, err_msg=key
        )


def test_a_priming_pass_changes_no_state_and_gives_the_current_forces(ample):
    """``step(state, params, prime=True)`` at a state with sliding contacts: positions,
    velocities, spins, contact history and step count stay as they are, and the forces are
    those of ``make_prime`` (the forces of the state as it is)."""
    from jdem import integrate

    _, _, scene, state = ample
    assert max(float(jnp.max(jnp.abs(h))) for h in state.history.values()) > 0
    primed = jax.jit(integrate.make_step(scene.system))(state, scene.params, jnp.asarray(True))
    want = jax.jit(integrate.make_prime(scene.system))(state, scene.params)
    for key in ("position", "velocity", "omega", "step"):
        np.testing.assert_array_equal(getattr(primed, key), getattr(state, key), err_msg=key)
    for key, h in state.history.items():
        np.testing.assert_array_equal(primed.history[key], h, err_msg=key)
    for key in ("force", "torque", "wall_force"):
        scale = float(jnp.max(jnp.abs(getattr(want, key))))
        np.testing.assert_allclose(
            getattr(primed, key), getattr(want, key), rtol=0, atol=1e-12 * scale, err_msg=key
        )
    stepped = jax.jit(integrate.make_step(scene.system))(state, scene.params, jnp.asarray(False))
    assert int(stepped.step) == int(state.step) + 1
    assert not np.array_equal(stepped.position, state.position)


def test_interrupted_run_keeps_its_frames_and_resumes_to_the_same_result(
    ample, tmp_path, monkeypatch, pile
):
    path, *_ = ample
    out = tmp_path / "killed.h5"
    scene = jdem.load_scene(pile, {"neighbor.capacity_multiplier": 4.0})
    calls = {"n": 0}
    original = runner._Progress.update

    def interrupt_after_two_chunks(self, done, new, steps):
        original(self, done, new, steps)
        calls["n"] += 1
        if calls["n"] == 3:  # first call reports 0 frames; then one per chunk
            raise KeyboardInterrupt

    monkeypatch.setattr(runner._Progress, "update", interrupt_after_two_chunks)
    with pytest.raises(KeyboardInterrupt):
        runner.run(scene, str(out), progress=False)
    with h5py.File(out, "r") as f:
        assert f.attrs["frames_written"] == 4 and "interrupted" in f.attrs["status"]
        assert f["frames/position"].shape[0] == 4
    monkeypatch.setattr(runner._Progress, "update", original)
    assert cli.main(["run", "--resume", str(out), "-q"]) == 0
    a, b = frames(path), frames(out)
    assert b["position"].shape == a["position"].shape
    for key in ("time", "position", "velocity", "omega", "wall_force"):
        np.testing.assert_array_equal(a[key], b[key])


def test_blow_up_stops_with_step_and_particle_after_flushing_frames(tmp_path, pile):
    scene = jdem.load_scene(
        pile, {"dt": 2.5e-3, "dt_check": False, "output_stride": 2, "duration": 1.0}
    )
    out = tmp_path / "blow.h5"
    with pytest.raises(runner.SimulationError) as err:
        runner.run(scene, str(out), progress=False)
    message = str(err.value)
    assert "run stopped at step" in message and "particle" in message
    assert err.value.step is not None and err.value.step > 0
    with h5py.File(out, "r") as f:
        assert f.attrs["status"].startswith("failed")
        written = f["frames/step"][()]
        assert len(written) >= 1 and np.all(np.isfinite(f["frames/position"][()]))
        # the frames on disk are all from before the failing step
        assert np.all(written < err.value.step) or err.value.particle is None


def test_hdf5_layout_units_and_provenance(ample):
    path, *_ = ample
    with h5py.File(path, "r") as f:
        n = f["particles/radius"].shape[0]
        nf = f.attrs["frames_written"]
        assert f["frames/time"].shape == (nf,)
        assert f["frames/position"].shape == (nf, n, 3)
        assert f["frames/velocity"].shape == (nf, n, 3)
        assert f["particles/kind"].attrs["names"] == "gravel,water"
        assert f["frames/position"].attrs["units"] == "m"
        assert f["frames/wall_force"].attrs["units"] == "N"
        for key in ("jdem_version", "scene_text", "params", "system", "overrides"):
            assert key in f.attrs
        assert f.attrs["status"] == "complete"
    # the stored scene text and overrides rebuild the same scene
    name, text, overrides = io.run_scene_source(path)
    assert name == "inline"
    assert "gravel-gravel" in text and overrides["neighbor.capacity_multiplier"] == 4.0


def test_wall_forces_carry_the_weight_of_a_resting_pile(ample):
    """Force balance (bed + walls) once the pile has come to rest: within 2 % of the weight."""
    path, *_ = ample
    run = io.read_frames(path)
    weight = 9.81 * run["mass"].sum()
    total_z = run["wall_force"][-1, :, 2].sum()
    speed = np.abs(run["velocity"][-1]).max()
    if speed < 0.01:  # at rest (the settled-pile test in test_gravel_dynamics is the strict one)
        assert -total_z == pytest.approx(weight, rel=0.02)


def test_cli_run_with_overrides_and_plot(tmp_path, capsys):
    out = tmp_path / "cli.h5"
    code = cli.main(
        [
            "run",
            "sabo_dam_gravel",
            "-o",
            str(out),
            "-q",
            "--set",
            "duration=0.004",
            "--set",
            "output_interval=0.002",
            "--set",
            "particles.0.counts=[4, 4, 4]",
        ]
    )
    assert code == 0
    with h5py.File(out, "r") as f:
        assert f["particles/radius"].shape == (12,)
        assert f["frames/time"].shape == (2,)
        assert "captured_fraction" in f["profiles"]
    assert cli.main(["plot", str(out), "--out", str(tmp_path / "pics")]) == 0
    assert (tmp_path / "pics" / "snapshots.png").stat().st_size > 10_000
    assert (tmp_path / "pics" / "profiles.png").stat().st_size > 10_000
    assert cli.main(["run", "sabo_dam_gravel", "--set", "dt=1.0", "-o", str(out)]) == 2
    assert "above the stable limit" in capsys.readouterr().err


COUNTED_CLI = """
import sys
from jax import monitoring
from jdem import cli
events = []
monitoring.register_event_listener(lambda event, **_: events.append(event))
assert cli.main(sys.argv[1:]) == 0
print("hits", events.count("/jax/compilation_cache/cache_hits"),
      "misses", events.count("/jax/compilation_cache/cache_misses"))
"""


def test_a_second_cli_run_loads_every_program_from_the_compilation_cache(tmp_path):
    """jdem.compile_cache: the first process compiles and stores, the second compiles nothing
    and writes the same frames bit for bit; JDEM_COMPILATION_CACHE=off leaves it off."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["JDEM_COMPILATION_CACHE"] = str(tmp_path / "xla")
    counts = []
    for name in ("first.h5", "second.h5"):
        args = ["run", "sabo_dam_gravel", "-q", "-o", str(tmp_path / name)]
        args += ["--set", "duration=0.004", "--set", "output_interval=0.002"]
        args += ["--set", "particles.0.counts=[4, 4, 4]"]
        proc = subprocess.run(
            [sys.executable, "-c", COUNTED_CLI, *args],
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr
        words = proc.stdout.split()
        counts.append((int(words[words.index("hits") + 1]), int(words[words.index("misses") + 1])))
    (hits0, misses0), (hits1, misses1) = counts
    assert misses0 > 5  # the step, the rollout, the allocation's programs (a program compiled
    # twice within the first process is a hit the second time)
    assert (hits1, misses1) == (hits0 + misses0, 0)
    first, second = frames(tmp_path / "first.h5"), frames(tmp_path / "second.h5")
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)
    env["JDEM_COMPILATION_CACHE"] = "off"
    code = "from jdem import compile_cache; print(compile_cache.enable())"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.stdout.split() == ["None"], proc.stderr


def test_escaping_particle_is_named_with_its_step(tmp_path, pile):
    """No walls: a fast particle leaves the domain box; the in-scan record names it."""
    scene = jdem.load_scene(pile, {"domain.walls": [], "gravity": 0.0, "duration": 0.05})
    v = np.zeros(scene.state.velocity.shape)
    v[7] = [5.0, 0.0, 0.0]  # 0.04 m box + 2 x 16 mm margin: out after ~14 ms
    state = scene.state.replace(velocity=jnp.asarray(v))
    scene = dataclasses.replace(scene, state=state)
    with pytest.raises(runner.SimulationError, match=r"particle 7 \(gravel\) left the domain"):
        runner.run(scene, str(tmp_path / "escape.h5"), progress=False)


def test_pure_rollout_records_a_list_overflow_in_health(pile):
    scene = jdem.load_scene(
        pile, {"neighbor.capacity_multiplier": 1.0, "neighbor.min_capacity": 1, "chunk_frames": 1}
    )
    final, _ = jdem.compiled_rollout(scene.system, 15)(scene.state, scene.params)
    assert bool(jdem.neighbors.overflowed(final.nbrs))
    assert int(final.health[2]) == OVERFLOW and int(final.health[1]) == -1


def test_a_restart_point_keeps_every_list_allocation(tmp_path, pile):
    """The restart datasets give back each list as it was: rows, flat list, reference and
    every capacity, the cell search's cell capacity (large scenes; it was once lost, and the
    first rebuild after a resume overflowed) and the "gw" wall list included."""
    scene = jdem.load_scene(pile, {"neighbor.cell_list": "on"})
    system = scene.system
    assert "gw" in scene.state.nbrs and system.cell_list
    nbrs = {  # capacities unlike a fresh allocation's, as after a replay
        name: dataclasses.replace(cl, cell_capacity=cl.cell_capacity + 3)
        if name in system.lists
        else cl
        for name, cl in scene.state.nbrs.items()
    }
    state = scene.state.replace(nbrs=nbrs)
    path = str(tmp_path / "restart.h5")
    writer = io.RunWriter(path, scene)
    writer.write_restart(state)
    writer.close()
    back, _ = io.read_restart(path, scene)
    assert jdem.neighbors.sizes(back.nbrs) == jdem.neighbors.sizes(state.nbrs)
    for name, cl in state.nbrs.items():
        got = back.nbrs[name]
        np.testing.assert_array_equal(np.asarray(got.idx), np.asarray(cl.idx), err_msg=name)
        np.testing.assert_array_equal(np.asarray(got.pairs), np.asarray(cl.pairs), err_msg=name)
        np.testing.assert_array_equal(
            np.asarray(got.candidates.reference_position),
            np.asarray(cl.candidates.reference_position),
            err_msg=name,
        )
