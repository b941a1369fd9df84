"""Rebuild and step cost of the seed scene with two skins, in one process, alternating
(docs/PERFORMANCE.md, T12):

    PYTHONSAFEPATH=1 python docs/bench/stop20/rebuild_skin.py N SKIN_MM,SKIN_MM [ROUNDS] [FRAMES]

N = 570 is the seed scene itself, larger N the scaled "mixed" scene of `jdem bench speed`.
Per skin: a forced rebuild of the three lists (10 scanned in one jit, as stop 19's
rebuild_time.py) and 20 scanned steps, on the state after FRAMES (default 100) output frames
(1.0 s of the seed run; the scaled scene has the seed's frames too: at N = 5,000, 100 frames
take over half an hour here); each round takes the best of 3
calls of each program. Prints the min and median over the rounds, and rebuild / step.
"""

import os
import statistics
import sys

import jax

import jdem
from jdem import neighbors
from jdem.bench.common import best_of
from jdem.bench.scaled import scaled_scene
from jdem.integrate import compiled_rollout, make_step

N = int(sys.argv[1])
SKINS = [float(s) for s in sys.argv[2].split(",")]
ROUNDS = int(sys.argv[3]) if len(sys.argv) > 3 else 8
FRAMES = int(sys.argv[4]) if len(sys.argv) > 4 else 100
K = 10


def scene_with(skin_mm):
    if N == 570:
        return jdem.load_scene("sabo_dam_seed", {"neighbor.skin": skin_mm * 1e-3})
    return jdem.load_scene(scaled_scene(N, "mixed", "float32", neighbor={"skin": skin_mm * 1e-3}))


def programs(scene):
    system, params = scene.system, scene.params
    state, _ = compiled_rollout(system, FRAMES)(scene.state, params)
    radius = state.particles.radius

    def rebuilds(x, nb):
        def body(c, _):
            x, nb = c
            nb = neighbors.rebuild(nb, x, radius, system)
            return (x + 1e-30 * nb["gg"].pairs[0, 0].astype(x.dtype), nb), None

        return jax.lax.scan(body, (x, nb), None, length=K)[0]

    step = make_step(system)

    def steps(s):
        return jax.lax.scan(lambda c, _: (step(c, params), None), s, None, length=20)[0]

    r = jax.jit(rebuilds).lower(state.position, state.nbrs).compile()
    s = jax.jit(steps).lower(state).compile()
    return (lambda: r(state.position, state.nbrs)), (lambda: s(state)), state


def best(f, per):
    return best_of(lambda: jax.block_until_ready(f()), 3)[0] / per * 1e6


progs = {mm: programs(scene_with(mm)) for mm in SKINS}
res = {mm: ([], []) for mm in SKINS}
for _ in range(ROUNDS):
    for mm, (rebuild, step, _) in progs.items():
        res[mm][0].append(best(rebuild, K))
        res[mm][1].append(best(step, 20))
for mm, (rb, st) in res.items():
    sizes = neighbors.sizes(progs[mm][2].nbrs)
    print(
        f"N={N} skin {mm:g} mm: rebuild min {min(rb):.0f} median {statistics.median(rb):.0f} us, "
        f"step min {min(st):.0f} median {statistics.median(st):.0f} us, rebuild/step (medians) "
        f"{statistics.median(rb) / statistics.median(st):.1f}; lists {sizes}; "
        f"load {os.getloadavg()[0]:.1f}"
    )
