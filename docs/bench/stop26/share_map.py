"""T18 lead: K members on D devices, two or more per device. Each device's share as one
vmapped batch (``jdem.members.over_members`` today) against its members one after the other
(``lax.map`` of a size-1 vmap, so that each member keeps its own rebuild decisions),
alternating in one process.

Usage: python share_map.py K D ROUNDS   e.g. `share_map.py 16 8 5`
"""

import statistics
import sys
import time

K, D, ROUNDS = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])

from jdem.members import use_cpu_devices  # noqa: E402

use_cpu_devices(D)

import jax  # noqa: E402
from jax.sharding import Mesh, PartitionSpec  # noqa: E402

import jdem  # noqa: E402
from jdem import checked  # noqa: E402
from jdem.bench.ensemble import member_configs  # noqa: E402
from jdem.bench.speed import build  # noqa: E402
from jdem.integrate import ENSEMBLE_AXIS, make_ensemble_rollout, make_rollout  # noqa: E402

FRAMES = 10
scene, cfg = build({"scene": "seed", "n": 570, "precision": "float32", "steps": 1000})
system, params = scene.system, scene.params
states = checked.stack([jdem.load_scene(c).state for c in member_configs(cfg, K)], system)
alone = jax.vmap(
    make_rollout(system, FRAMES, axis_name=ENSEMBLE_AXIS),
    in_axes=(0, None),
    axis_name=ENSEMBLE_AXIS,
)


def one_after_another(share, p):
    def member(s):
        out = alone(jax.tree_util.tree_map(lambda a: a[None], s), p)
        return jax.tree_util.tree_map(lambda a: a[0], out)

    return jax.lax.map(member, share)


mesh = Mesh(jax.devices()[:D], ("members",))
mapped = jax.shard_map(
    one_after_another,
    mesh=mesh,
    in_specs=(PartitionSpec("members"), PartitionSpec()),
    out_specs=PartitionSpec("members"),
    check_vma=False,
)
programs = {
    "vmap share": jax.jit(make_ensemble_rollout(system, FRAMES)),
    "map share": jax.jit(mapped),
}
current = {}
for name, f in programs.items():
    t = time.perf_counter()
    current[name] = jax.block_until_ready(f(states, params))[0]
    print(name, "first call", round(time.perf_counter() - t, 1), "s", flush=True)
walls = {n: [] for n in programs}
cpus = {n: [] for n in programs}
for _ in range(ROUNDS):
    for name, f in programs.items():
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(f(current[name], params))
        walls[name].append(time.perf_counter() - t0)
        cpus[name].append(time.process_time() - c0)
        current[name] = out[0]
        assert not checked.overflowed(out[0]), name
steps = FRAMES * system.stride
for name in programs:
    wall, cpu = statistics.median(walls[name]), statistics.median(cpus[name])
    print(
        f"K={K} D={D} {name:10} {1e6 * wall / steps / K:7.1f} us/member-step "
        f"(cpu {1e6 * cpu / steps / K:6.1f})"
    )
print(
    "vmap/map per round",
    [round(a / b, 3) for a, b in zip(walls["vmap share"], walls["map share"], strict=True)],
)
