"""Kernel times of 20 scanned steps of the plain box (gravel, no pillars) at N (T16).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python docs/bench/stop24/box_trace.py 5000
"""

import sys

import jax
from kernels import profile

from jdem import neighbors
from jdem.bench import speed
from jdem.integrate import compiled_step, make_step

N = int(sys.argv[1])
scene, _ = speed.build(
    {"scene": "gravel", "n": N, "precision": "float32", "steps": 200, "no_pillars": True}
)
system, params = scene.system, scene.params
stepped = compiled_step(system)
state = scene.state
for _ in range(100):
    state = stepped(state, params)
step = make_step(system)
K = 20
f = (
    jax.jit(lambda s: jax.lax.scan(lambda c, _: (step(c, params), None), s, None, length=K)[0])
    .lower(state)
    .compile()
)
us, times, kinds = profile(f, state, K, "/tmp/box_trace")
print(f"box N={N}: {us:.0f} us per step; kernels sum {sum(times.values()):.0f}")
print(neighbors.sizes(state.nbrs))
for k, t in times.most_common(25):
    print(f"  {t:7.1f} {kinds[k]} {k}")
