"""In a process with 8 CPU devices: member 0 alone timed right after a call of the 8 members
spread over the devices, and after the same call followed by a pause (T18).

Usage: python after_spread.py ROUNDS PAUSE_S
"""

import statistics
import sys
import time

ROUNDS, PAUSE = int(sys.argv[1]), float(sys.argv[2])

from jdem.members import use_cpu_devices  # noqa: E402

use_cpu_devices(8)

import jax  # noqa: E402

import jdem  # noqa: E402
from jdem import checked  # noqa: E402
from jdem.bench.ensemble import member_configs  # noqa: E402
from jdem.bench.speed import build  # noqa: E402
from jdem.integrate import make_ensemble_rollout  # noqa: E402

FRAMES = 10
scene, cfg = build({"scene": "seed", "n": 570, "precision": "float32", "steps": 1000})
system, params = scene.system, scene.params
states = checked.stack([jdem.load_scene(c).state for c in member_configs(cfg, 8)], system)
single = jdem.compiled_rollout(system, FRAMES)
spread = jax.jit(make_ensemble_rollout(system, FRAMES))
one = jax.tree_util.tree_map(lambda a: a[0], states)
one = jax.block_until_ready(single(one, params))[0]
states = jax.block_until_ready(spread(states, params))[0]
times = {
    "alone, right after the spread": [],
    f"alone, {PAUSE} s after the spread": [],
    "alone, after alone": [],
}
for _ in range(ROUNDS):
    for name in times:
        if "after the spread" in name:
            states = jax.block_until_ready(spread(states, params))[0]
            if name.startswith(f"alone, {PAUSE}"):
                time.sleep(PAUSE)
        else:
            one = jax.block_until_ready(single(one, params))[0]
        t0 = time.perf_counter()
        one = jax.block_until_ready(single(one, params))[0]
        times[name].append(time.perf_counter() - t0)
steps = FRAMES * system.stride
for name, ts in times.items():
    print(
        f"{name:36s} {1e6 * statistics.median(ts) / steps:7.1f} us/step "
        f"(min {1e6 * min(ts) / steps:6.1f})"
    )
