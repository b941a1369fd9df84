"""How much of a scanned step is the force evaluation, once nothing in it is dead code
(docs/PERFORMANCE.md, T8).

    .venv/bin/python docs/bench/force_history_cost.py [SCENE] [N] [ROUNDS]

SCENE is a `jdem bench speed` scene (gravel, seed, ...). The scene first flows for 2,000 steps;
then, in one process and alternating, three programs of 20 scanned passes each are timed on
that state (best of 5 calls per round, µs per pass):

- force only: the force function's force feeds the next pass; its torques and new contact
  history are unused, so XLA drops them (what `--profile` measured before stop 17);
- force carried: force, torque and history all feed the next pass (what `--profile` measures now);
- step: the whole velocity-Verlet step (`jdem.integrate.make_step`).
"""

import os
import sys
import time

import jax

from jdem.bench import speed
from jdem.bench.speed import carried_forces
from jdem.forces import make_force_fn
from jdem.integrate import compiled_rollout, make_step

SCENE = sys.argv[1] if len(sys.argv) > 1 else "gravel"
N = int(sys.argv[2]) if len(sys.argv) > 2 else 5000
ROUNDS = int(sys.argv[3]) if len(sys.argv) > 3 else 2
PASSES = 20

scene, _ = speed.build({"scene": SCENE, "n": N, "precision": "float32", "steps": 200})
system, params = scene.system, scene.params
state, _ = compiled_rollout(system, 100)(scene.state, params)  # 100 frames of 20 steps
fn = make_force_fn(system)
p = state.particles


def force_only(s):
    def body(x, _):
        out = fn(x, s.velocity, s.omega, s.history, s.nbrs, p, params)
        return x + 1e-30 * out.force, None

    return jax.lax.scan(body, s.position, None, length=PASSES)[0]


step = make_step(system)


def steps(s):
    return jax.lax.scan(lambda c, _: (step(c, params), None), s, None, length=PASSES)[0]


programs = {
    name: jax.jit(f).lower(state).compile()
    for name, f in {
        "force_only": force_only,
        "force_carried": carried_forces(fn, params, PASSES),
        "steps": steps,
    }.items()
}


def best_us(f) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(f(state))
        best = min(best, time.perf_counter() - t0)
    return best / PASSES * 1e6


print(f"{SCENE} N={system.n}, float32, {jax.devices()[0].device_kind}, {os.cpu_count()} cpus")
for r in range(ROUNDS):
    times = {name: best_us(f) for name, f in programs.items()}
    cells = ", ".join(f"{name} {us:.0f} us" for name, us in times.items())
    print(f"round {r + 1}: {cells}; load {os.getloadavg()[0]:.1f}", flush=True)
