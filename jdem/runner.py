"""The host loop of a long run: chunks, overflow replay, health checks, HDF5, progress.

Each chunk is one call of the cached jitted rollout. After it the host checks
neighbour-list overflow (then widens the lists and replays the chunk from its
saved start state, so the result equals a run with ample capacity), the in-scan
health record (first step with a NaN/inf or an escaped particle) and the energy
budget, then appends the frames and a restart point to the HDF5 file.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import jax
import numpy as np

from jdem import checked, interrupts, io, neighbors, observe, outputs, stability
from jdem.integrate import compiled_chunk
from jdem.state import HEALTH_REASONS
from jdem.system import KIND_NAMES
from jdem.validate import reference_params, validate_params


class SimulationError(RuntimeError):
    """A run became unphysical; frames up to the failure are already on disk."""

    def __init__(self, message, step=None, particle=None):
        super().__init__(message)
        self.step, self.particle = step, particle


@dataclass
class RunResult:
    """Summary of a run: file, frames, wall and compile time [s], steps, overflow replays."""

    path: str | None
    frames_written: int
    wall_seconds: float
    compile_seconds: float
    steps: int
    replays: int
    n_particles: int

    @property
    def particle_steps_per_second(self) -> float:
        """Throughput after compile (replayed chunks count as lost time)."""
        return self.n_particles * self.steps / max(self.wall_seconds - self.compile_seconds, 1e-12)


def energy_budget(scene) -> float:
    """Initial kinetic energy plus potential energy above the flume's lowest corner [J]."""
    p = scene.state.particles
    m = np.asarray(p.mass)
    x = np.asarray(scene.state.position, float)
    v = np.asarray(scene.state.velocity, float)
    g = np.asarray(scene.params.gravity, float)
    dom = scene.config["domain"]
    lo, hi = np.zeros(3), np.asarray([dom["length"], dom["width"], dom["height"]])
    corner = np.where(g > 0, hi, lo)  # the lowest point of the flume along gravity
    potential = np.sum(m * ((corner - x) @ g))
    return float(0.5 * np.sum(m * np.sum(v * v, 1)) + max(potential, 0.0))


def kinetic_energy(frames, mass) -> np.ndarray:
    v = np.asarray(frames.velocity, float)
    return 0.5 * np.sum(np.asarray(mass)[None] * np.sum(v * v, -1), -1)


class _Progress:
    def __init__(self, scene, enabled):
        self.total = scene.n_frames
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, unit="frame", dynamic_ncols=True)
        self.dt, self.stride, self.t0 = scene.dt, scene.system.stride, time.perf_counter()
        self.compile_seconds = 0.0  # excluded from the steps/s shown

    def update(self, done, new, steps_run):
        if self.bar is None:
            return
        rate = steps_run / max(time.perf_counter() - self.t0 - self.compile_seconds, 1e-9)
        self.bar.set_postfix_str(f"t={done * self.stride * self.dt:.4g} s, {rate:,.0f} steps/s")
        self.bar.update(new)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _describe_failure(scene, health):
    step, particle, reason = (int(v) for v in health)
    n = len(scene.kind)
    what = f"particle {particle} ({KIND_NAMES[int(scene.kind[min(particle, n - 1)])]})"
    if particle >= n:  # the logs follow the particles in the health record
        what = f"log {particle - n}"
    return (
        f"run stopped at step {step} (t = {step * scene.dt:.6g} s): {what} "
        f"{HEALTH_REASONS[reason]}. Frames up to that point are saved. "
        f"Usual causes: dt too large for the contact stiffness (dt = {scene.dt:.3g} s, "
        f"estimated limit {scene.limit.dt:.3g} s from {scene.limit.term}) or a missing wall."
    )


def _energy_failure(scene, frames, bad, budget) -> SimulationError:
    step = int(frames.step[bad])
    v = np.asarray(frames.velocity[bad], float)
    m = np.asarray(scene.state.particles.mass)
    worst = int(np.argmax(m * np.sum(v * v, 1)))
    return SimulationError(
        f"run stopped at step {step} (t = {step * scene.dt:.6g} s): the kinetic energy "
        f"exceeds 10x the energy available in the scene ({budget:.4g} J), the explicit "
        f"scheme is unstable (fastest: particle {worst}, "
        f"{KIND_NAMES[int(scene.kind[worst])]}, {np.linalg.norm(v[worst]):.3g} m/s); "
        f"reduce dt (now {scene.dt:.3g} s, estimated limit "
        f"{scene.limit.dt:.3g} s from {scene.limit.term})",
        step,
        worst,
    )


def _write_checked(writer, scene, frames, new, budget):
    """Append a chunk's frames (those before a failure) and its restart point, or raise."""
    health = np.asarray(new.health)
    if health[0] >= 0:
        if writer:
            writer.append(frames, int(np.sum(frames.step < health[0])))
        raise SimulationError(_describe_failure(scene, health), int(health[0]), int(health[1]))
    bad = stability.energy_blowup(kinetic_energy(frames, scene.state.particles.mass), budget)
    if bad >= 0:
        if writer:
            writer.append(frames, bad)
        raise _energy_failure(scene, frames, bad, budget)
    if writer:
        writer.append(frames)
        writer.write_restart(new)


def _open_writer(scene, path, resume):
    """(writer, start state, frames done) for a new run file or one to resume."""
    if not path:
        return None, scene.state, 0
    if not resume:
        return io.RunWriter(path, scene), scene.state, 0
    io.check_resume(path, scene)
    writer = io.RunWriter(path, scene, resume=True)
    state, done = io.read_restart(path, scene)
    writer.truncate(done)
    writer.set_plan(scene)
    writer.set_status("running")
    return writer, state, done


RESUME_HINT = "resumable: jdem run --resume FILE"


def run(scene, path=None, resume: bool = False, progress: bool = True, write_profiles=True):
    """Run ``scene`` to its duration in checked chunks, writing frames to ``path`` (HDF5).

    With ``resume`` the run continues from the restart point stored in ``path`` and gives the
    same frames as an uninterrupted run; the file must belong to ``scene`` (same System apart
    from output settings, same Params, particles and initial state: a longer or shorter
    duration is fine). Ctrl-C (SIGINT) and SIGTERM stop the run at the next safe point (after
    a compile or a chunk): the file is marked interrupted, stays resumable, and
    :class:`jdem.interrupts.Interrupted` (a KeyboardInterrupt) is raised.

    Raises:
      jdem.ParamsError: ``scene.params`` do not fit the scene (before anything is written).
      jdem.io.RunFileError: the file cannot be written, or cannot be resumed with this scene.
      SimulationError: NaN/inf, escape or energy blow-up (the frames before it are flushed).
    """
    system, params = scene.system, scene.params
    validate_params(params, reference_params(system, params), "scene.params")
    held = outputs.lock(path) if path else contextlib.nullcontext()
    with interrupts.deferred() as stop, held:  # the lock: from the resume check to the end
        writer, state, done = _open_writer(scene, path, resume)
        budget = energy_budget(scene)
        bar = _Progress(scene, progress)
        bar.update(done, done, 0)
        t_start, compile_s, replays, steps_run = time.perf_counter(), 0.0, 0, 0
        executables = {}
        try:
            stop.check()
            while done < scene.n_frames:
                count = min(system.chunk_frames, scene.n_frames - done)

                def chunk(start, count=count):
                    nonlocal compile_s
                    # one program for every chunk length; a new one only for wider lists
                    key = tuple(sorted(neighbors.sizes(start.nbrs).items()))
                    if key not in executables:
                        t0 = time.perf_counter()
                        stop.at("the compile")
                        rollout = compiled_chunk(system, system.chunk_frames)
                        lowered = rollout.lower(start, params, count)
                        interrupts.event("compile")
                        executables[key] = lowered.compile()
                        compile_s += time.perf_counter() - t0
                        stop.check()  # a safe point: the compile is done, nothing is running
                    stop.at("the chunk in progress and its write")
                    new, frames = executables[key](start, params, count)
                    frames = jax.tree_util.tree_map(lambda a: a[:count], frames)
                    interrupts.event("chunk")
                    return jax.block_until_ready((new, frames))

                (new, frames), state, widened = checked.call(chunk, state, system)
                replays += widened
                frames = jax.tree_util.tree_map(np.asarray, frames)
                _write_checked(writer, scene, frames, new, budget)
                state, done = new, done + count
                steps_run += count * system.stride
                bar.compile_seconds = compile_s
                bar.update(done, count, steps_run)
                stop.check()  # a safe point: the chunk and its restart point are on disk
            if writer:
                writer.set_status("complete")
        except KeyboardInterrupt:
            if writer:
                writer.set_status(f"interrupted after {done} frames; {RESUME_HINT}")
            raise
        except outputs.WriteFailed:
            raise  # the file stays as it was at its last flush: status running, resumable
        except (SimulationError, checked.ListOverflowError) as err:
            if writer:
                writer.set_status(f"failed: {err}")
            raise
        except Exception as err:
            if writer:
                writer.set_status(
                    f"stopped by {type(err).__name__} after {done} frames: {err}; {RESUME_HINT}"
                )
            raise
        finally:
            bar.close()
            if writer:
                try:
                    if write_profiles and writer.frames_written and not writer.file.failed:
                        observe.write_profiles(writer, scene)
                finally:
                    writer.close()
    wall = time.perf_counter() - t_start
    return RunResult(path, done, wall, compile_s, steps_run, replays, system.n), state
