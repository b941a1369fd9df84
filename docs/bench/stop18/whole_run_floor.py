"""Whole `jdem.runner.run`s of the gravel dam scene at N particles for DURATION seconds, with the
default list floor (neighbor.min_capacity = 12) and with min_capacity = 4, twice each in one
process, alternating (docs/PERFORMANCE.md, T9):

    PYTHONSAFEPATH=1 python docs/bench/stop18/whole_run_floor.py N DURATION
"""

import os
import sys
import time

import jdem
from jdem.bench.scaled import scaled_scene
from jdem.bench.speed import SCENES
from jdem.runner import run

N, DURATION = int(sys.argv[1]), float(sys.argv[2])
for min_capacity in (12, 4, 12, 4):
    cfg = scaled_scene(
        N, SCENES["gravel"], "float32", duration=DURATION, neighbor={"min_capacity": min_capacity}
    )
    scene = jdem.load_scene(cfg)
    path = f"whole_run_floor_{min_capacity}.h5"
    t0 = time.perf_counter()
    result, _ = run(scene, path, progress=False, write_profiles=False)
    wall = time.perf_counter() - t0
    rate = result.n_particles * result.steps / (wall - result.compile_seconds)
    print(
        f"min_capacity {min_capacity}: {result.steps} steps, wall {wall:.1f} s, "
        f"compile {result.compile_seconds:.1f} s, replays {result.replays}, "
        f"{rate / 1e6:.2f} M p-steps/s after compile, load {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    os.remove(path)
