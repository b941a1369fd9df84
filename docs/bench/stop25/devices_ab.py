"""K seed members spread over d of the process's D CPU devices, for each d, against one run;
alternating in one process, per-member µs per step (wall and process CPU time).

Usage: python devices_ab.py K D ROUNDS d1,d2,...   e.g. `devices_ab.py 8 8 5 1,2,4,8`
(d = 1 is the members as one vmapped batch on one device). The seed at N = 570, float32,
members with the packings of `jdem bench speed --ensemble K`.
"""

from __future__ import annotations

import statistics
import sys
import time

K, D, ROUNDS = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
DS = [int(x) for x in sys.argv[4].split(",")]

from jdem.members import use_cpu_devices  # noqa: E402

use_cpu_devices(D)

import jax  # noqa: E402

import jdem  # noqa: E402
from jdem import checked  # noqa: E402
from jdem.bench.ensemble import member_configs  # noqa: E402
from jdem.bench.speed import build  # noqa: E402
from jdem.integrate import make_ensemble_rollout  # noqa: E402

FRAMES = 10
scene, cfg = build({"scene": "seed", "n": 570, "precision": "float32", "steps": 1000})
system = scene.system
states = checked.stack([jdem.load_scene(c).state for c in member_configs(cfg, K)], system)
params = scene.params
member0 = jax.tree_util.tree_map(lambda a: a[0], states)
programs = {"single": (jdem.compiled_rollout(system, FRAMES), member0, 1)}
for d in DS:
    fn = jax.jit(make_ensemble_rollout(system, FRAMES, devices=jax.devices()[:d]))
    programs[f"d={d}"] = (fn, states, K)
current = {name: jax.block_until_ready(f(s, params))[0] for name, (f, s, _) in programs.items()}
walls = {name: [] for name in programs}
cpus = {name: [] for name in programs}
for _ in range(ROUNDS):
    for name, (f, _, _) in programs.items():
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(f(current[name], params))
        walls[name].append(time.perf_counter() - t0)
        cpus[name].append(time.process_time() - c0)
        current[name] = out[0]
        assert not checked.overflowed(out[0]), name
steps = FRAMES * system.stride
single = statistics.median(walls["single"]) / steps
for name, (_, _, members) in programs.items():
    wall = statistics.median(walls[name]) / steps / members
    cpu = statistics.median(cpus[name]) / steps / members
    print(
        f"D={D} {name:7} {1e6 * wall:8.1f} us/member-step (cpu {1e6 * cpu:6.1f})  "
        f"gain {single / wall:5.2f}"
    )
