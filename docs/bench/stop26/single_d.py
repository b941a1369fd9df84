"""Member 0 of the seed (N = 570, float32) alone in a process with D CPU devices, each timed
call followed by a fixed NumPy workload as a host-speed reference (T18).

Usage: OPENBLAS_NUM_THREADS=1 python single_d.py D ROUNDS; run it for D = 1 and 8 in turn.
"""

import os
import statistics
import sys
import time

D, ROUNDS = int(sys.argv[1]), int(sys.argv[2])

from jdem.members import use_cpu_devices  # noqa: E402

use_cpu_devices(D)

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jdem  # noqa: E402
from jdem.bench.speed import build  # noqa: E402

FRAMES = 10
scene, _ = build({"scene": "seed", "n": 570, "precision": "float32", "steps": 1000})
rollout = jdem.compiled_rollout(scene.system, FRAMES)
state = jax.block_until_ready(rollout(scene.state, scene.params))[0]
a = np.random.default_rng(0).normal(size=(200, 200))


def reference():
    x = a
    for _ in range(300):
        x = np.tanh(x @ a * 0.01)
    return x


walls, cpus, refs = [], [], []
for _ in range(ROUNDS):
    t0, c0 = time.perf_counter(), time.process_time()
    state = jax.block_until_ready(rollout(state, scene.params))[0]
    walls.append(time.perf_counter() - t0)
    cpus.append(time.process_time() - c0)
    t0 = time.perf_counter()
    reference()
    refs.append(time.perf_counter() - t0)
steps = FRAMES * scene.system.stride
wall, cpu, ref = (statistics.median(v) for v in (walls, cpus, refs))
print(
    f"D={D} async={jax.config.values['jax_cpu_enable_async_dispatch']} "
    f"threads={len(os.listdir('/proc/self/task'))} us/step {1e6 * wall / steps:6.1f} "
    f"cpu {1e6 * cpu / steps:6.1f} ref ms {1e3 * ref:6.1f} step/ref {1e3 * wall / steps / ref:.3f}"
)
