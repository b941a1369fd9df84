"""A variant of the force evaluation against the tree's, in one process (PERFORMANCE.md T12).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop20/ab_step.py VARIANT SCENE N [box]

VARIANT is a module of this folder with ``use(on)``: ``soa_gg`` (gravel pairs with (3, P)
vectors), ``stage_walls`` (the gravel-wall law staged) or ``sparse_toggle`` (the law only on
touching (particle, plane) entries: apply ``sparse_walls.patch`` to the tree first; SG / SW = 0
or 1 pick the gravel and water planes). ``box`` drops the pillars. The scene flows for 2,000
steps; then both programs (50 scanned steps each) are compared on that state: their forces,
then 10 alternating rounds of best-of-5 calls, min and median µs per step.
"""

import importlib
import os
import statistics
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from jdem.bench import speed  # noqa: E402
from jdem.bench.common import best_of  # noqa: E402
from jdem.forces import make_force_fn  # noqa: E402
from jdem.integrate import compiled_rollout, make_step  # noqa: E402

variant = importlib.import_module(sys.argv[1])
SCENE, N = sys.argv[2], int(sys.argv[3])
extra = {"no_pillars": True} if "box" in sys.argv[4:] else {}
PASSES = 50
scene, _ = speed.build({"scene": SCENE, "n": N, "precision": "float32", "steps": 200, **extra})
system, params = scene.system, scene.params
state, _ = compiled_rollout(system, 100)(scene.state, params)
progs, outs = {}, {}
for name, on in [("tree", False), ("variant", True)]:
    variant.use(on)
    fn = make_force_fn(system)
    outs[name] = jax.jit(
        lambda s, fn=fn: fn(s.position, s.velocity, s.omega, s.history, s.nbrs, s.particles, params)
    )(state)
    step = make_step(system)

    def steps(s, step=step):
        return jax.lax.scan(lambda c, _: (step(c, params), None), s, None, length=PASSES)[0]

    progs[name] = jax.jit(steps).lower(state).compile()
a, b = outs["tree"], outs["variant"]
for k in ("force", "torque", "wall_force", "pressure"):
    x, y = np.asarray(getattr(a, k)), np.asarray(getattr(b, k))
    if x.size:
        scale = max(float(np.abs(x).max()), 1e-30)
        print(k, "max |diff| / max |value|", float(np.abs(x - y).max()) / scale)


def best(f):
    return best_of(lambda: jax.block_until_ready(f(state)), 5)[0] / PASSES * 1e6


res = {n: [] for n in progs}
for _ in range(10):
    for n in res:
        res[n].append(best(progs[n]))
print(f"{SCENE} N={system.n} {extra}: min / median us per step",
      {n: (round(min(v)), round(statistics.median(v))) for n, v in res.items()},
      f"load {os.getloadavg()[0]:.1f}")
