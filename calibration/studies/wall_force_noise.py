"""How noisy the force on the dam break's end wall is across packings, sampled at 1 kHz frames
and averaged over each millisecond (docs/VALIDATION.md, §8).

The Koshizuka & Oka dam break (scene ``dam_break_ko``, its shipped coefficients) to 0.3 s on
three packings, recording the x force on the downstream wall at every step. From the first
millisecond with a force on the wall on, it prints the packings' standard deviation against the
root mean square of their mean, for the value at each 1 ms frame (what a run's frames record)
and for the mean over each millisecond (what a 1 kHz load cell integrates). Run (about a
minute):

    .venv/bin/python calibration/studies/wall_force_noise.py
"""

from __future__ import annotations

import jax
import numpy as np

from jdem.calibrate.experiment import member_scenes
from jdem.integrate import make_rollout
from jdem.observe import end_wall

SCENE = "dam_break_ko"
OVERRIDES = {"duration": 0.3, "domain.height": 0.5}  # the run-up rises above the scene's 0.2 m
PACKINGS = 3
FRAME = 1e-3  # [s]


def wall_force_every_step() -> tuple[np.ndarray, float]:
    """The x force on the end wall at every step (packings, steps) [N], and dt [s]."""
    dt = float(member_scenes(SCENE, OVERRIDES, 1)[0].dt)
    forces = []
    for scene in member_scenes(SCENE, {**OVERRIDES, "output_interval": dt}, PACKINGS):
        wall = end_wall(scene)
        rollout = make_rollout(
            scene.system, scene.n_frames, record=lambda s, p, wall=wall: s.wall_force[wall, 0]
        )
        forces.append(np.asarray(jax.jit(rollout)(scene.state, scene.params)[1]))
    return np.array(forces), dt


def main() -> None:
    force, dt = wall_force_every_step()
    per = int(round(FRAME / dt))
    frames = force.shape[1] // per
    sampled = force[:, per - 1 : frames * per : per]
    averaged = force[:, : frames * per].reshape(len(force), frames, per).mean(axis=2)
    first = int(np.argmax(np.abs(averaged).max(axis=0) > 1e-4))
    print(
        f"dt = {dt:.4g} s, {per} steps per ms; "
        f"first force on the wall at {(first + 1) * FRAME:.3f} s"
    )
    for label, series in (
        ("sampled at each 1 ms frame", sampled),
        ("averaged over each ms", averaged),
    ):
        tail = series[:, first:]
        spread = tail.std(axis=0, ddof=1).mean()
        rms = np.sqrt(np.mean(tail.mean(axis=0) ** 2))
        print(
            f"{label}: packings' spread {spread:.3f} N against the mean's rms {rms:.3f} N "
            f"({spread / rms:.2f}); peak of the mean {tail.mean(axis=0).max():.3f} N"
        )


if __name__ == "__main__":
    main()
