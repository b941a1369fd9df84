"""One gather of each stencil cell's (start, count) against two gathers (T13), in one process.

    PYTHONSAFEPATH=1 PYTHONPATH=<tree at 4ed890f> python docs/bench/stop21/stacked_gather.py

The variant is the tree's own `cell_search_pairs` with its two gathers replaced by one (its
source rewritten at run time, so run it on 4ed890f, before the change was adopted). Scaled
mixed scene, N = 5,000, after 200 steps; checks equal rows, then 4 alternating rounds of the
best of 3 calls of 5 scanned searches per list: min and median us per search.
"""

import inspect
import statistics

import jax
import jax.numpy as jnp
import numpy as np

import jdem
from jdem import neighbors
from jdem.bench.common import best_of
from jdem.bench.scaled import scaled_scene
from jdem.integrate import compiled_step

OLD = """    first = start[near_cell]  # (n_rows, stencil cells)
    held = jnp.where(inside, count[near_cell], 0)"""
NEW = """    both = jnp.stack([start, count], -1)[near_cell]
    first = both[..., 0]
    held = jnp.where(inside, both[..., 1], 0)"""
source = inspect.getsource(neighbors.cell_search_pairs)
assert OLD in source, "run this on 4ed890f (the change is already in this tree)"
space = dict(vars(neighbors))
exec(source.replace(OLD, NEW).replace("def cell_search_pairs(", "def stacked("), space)
variants = {"two gathers": neighbors.cell_search_pairs, "one gather": space["stacked"]}

scene = jdem.load_scene(scaled_scene(5000, "mixed", "float32", neighbor={"skin": 0.00075}))
system, params = scene.system, scene.params
state, step = scene.state, compiled_step(system)
for _ in range(200):
    state = step(state, params)
x, radius = state.position, state.particles.radius
K = 5


def program(name, fn):
    cl = state.nbrs[name]

    def run(x):
        def body(x, _):
            idx, over = fn(name, x, radius, cl.idx.shape[1], cl.cell_capacity, system)
            return x + 1e-30 * (jnp.sum(idx) + over).astype(x.dtype), None

        return jax.lax.scan(body, x, None, length=K)[0]

    return jax.jit(run).lower(x).compile()


progs = {}
for name, cl in state.nbrs.items():
    rows = [
        np.asarray(jax.jit(f, static_argnums=(0, 3, 4, 5))(
            name, x, radius, cl.idx.shape[1], cl.cell_capacity, system)[0])
        for f in variants.values()
    ]
    print(name, "equal rows", np.array_equal(*rows))
    for label, f in variants.items():
        progs[f"{name} {label}"] = program(name, f)
res = {n: [] for n in progs}
for _ in range(4):
    for n, p in progs.items():
        res[n].append(best_of(lambda p=p: jax.block_until_ready(p(x)), 3)[0] / K * 1e6)
print({n: (round(min(v)), round(statistics.median(v))) for n, v in res.items()})
