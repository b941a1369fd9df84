"""The water-water cell search with the full 27-cell stencil and with 14 cells (T13).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree at 68e04a8> python docs/bench/stop21/half_stencil_bound.py

On 68e04a8 (before the half stencil), swapping NEIGHBOUR_CELLS for its last 14 entries times
the search's cost with half the cells (not its pairs: the index test is the full stencil's);
scaled mixed scene, N = 5,000, initial state. Also times "wg" for scale.
"""
import statistics, sys, jax, numpy as np
import jdem
from jdem import neighbors
from jdem.bench.common import best_of
from jdem.bench.scaled import scaled_scene
scene = jdem.load_scene(scaled_scene(5000, "mixed", "float32", neighbor={"skin": 0.00075}))
system, state = scene.system, scene.state
x, radius = state.position, state.particles.radius
K = 5
FULL = neighbors.NEIGHBOUR_CELLS
HALF = FULL[13:]  # offset 0 and the 13 lexicographically after it (ij order: index 13 = (0,0,0))
print(FULL[13], len(HALF))
def prog(name, cells):
    neighbors.NEIGHBOUR_CELLS = cells
    cl = state.nbrs[name]
    def f(x):
        def body(x, _):
            idx, over = neighbors.cell_search_pairs(name, x, radius, cl.idx.shape[1], cl.cell_capacity, system)
            pairs, _ = neighbors.flat_pairs(idx, cl.pairs.shape[1], neighbors.pad_value(name, system))
            return x + 1e-30 * pairs[0, -1].astype(x.dtype), None
        return jax.lax.scan(body, x, None, length=K)[0]
    out = jax.jit(f).lower(x).compile()
    neighbors.NEIGHBOUR_CELLS = FULL
    return out
progs = {"ww27": prog("ww", FULL), "ww14": prog("ww", HALF), "wg27": prog("wg", FULL)}
res = {n: [] for n in progs}
for _ in range(4):
    for n, p in progs.items():
        res[n].append(best_of(lambda: jax.block_until_ready(p(x)), 3)[0] / K * 1e6)
print({n: (round(min(v)), round(statistics.median(v))) for n, v in res.items()})
