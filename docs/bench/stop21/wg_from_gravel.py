"""Tried and dropped (T13): water-gravel rows from a search of each gravel's water neighbours,
the kept (gravel, water) candidates sorted by (water, gravel) into water rows.

    PYTHONSAFEPATH=1 PYTHONPATH=<tree at 2f615cc> python docs/bench/stop21/wg_from_gravel.py

Checks the pair set against the tree's search on a state with the water scattered through the
gravel block, then times both (with the flat list) on the scaled mixed scene at N = 5,000.
"""
import math, statistics, sys, jax, jax.numpy as jnp, numpy as np
import jdem
from jdem import neighbors as nb
from jdem.neighbors import _grid, _shift, NEIGHBOUR_CELLS, stage, pack_rows, select_columns, cell_order
from jdem.bench.common import best_of
from jdem.bench.scaled import scaled_scene

def wg_from_gravel(position, radius, width, cell_capacity, flat_capacity, system):
    """wg rows (water rows, gravel partners) from a search of each gravel's water neighbours."""
    ng, nw = system.n_gravel, system.n_water
    cells, edge = _grid("wg", system)
    x = _shift(position, system)
    xg, rg = x[:ng], radius[:ng]
    xw, rw = x[ng:], radius[ng:]
    shape = jnp.asarray(cells, jnp.int32)
    def cell_of(pos):
        c = jnp.floor(pos / jnp.asarray(edge, pos.dtype)).astype(jnp.int32)
        return jnp.clip(c, 0, shape - 1)
    def linear(c):
        return c[..., 0] + cells[0] * (c[..., 1] + cells[1] * c[..., 2])
    n_cells = int(np.prod(cells))
    order, lin_sorted = cell_order(linear(cell_of(xw)), n_cells)
    start = jnp.full((n_cells,), nw, jnp.int32).at[lin_sorted].min(jnp.arange(nw, dtype=jnp.int32))
    count = jnp.zeros((n_cells,), jnp.int32).at[lin_sorted].add(1)
    around = cell_of(xg)[:, None, :] + jnp.asarray(NEIGHBOUR_CELLS, jnp.int32)[None]
    inside = jnp.all((around >= 0) & (around < shape), -1)
    near_cell = jnp.where(inside, linear(jnp.clip(around, 0, shape - 1)), 0)
    cell = jnp.stack([start, count], -1)[near_cell]
    first, held = cell[..., 0], jnp.where(inside, cell[..., 1], 0)
    k = jnp.arange(cell_capacity, dtype=jnp.int32)
    listed = k[None, None, :] < held[..., None]
    slot = jnp.minimum(first[..., None] + k, nw - 1)
    partner = jnp.where(listed, order[slot], nw).reshape(ng, -1)  # water index per candidate
    j = jnp.minimum(partner, nw - 1)
    d2 = sum((xg[:, None, c] - xw[j, c]) ** 2 for c in range(3))
    reach = rg[:, None] + rw[j] + system.skin
    keep = (partner < nw) & (d2 < reach * reach)
    # every kept (gravel, water) candidate into one list, ordered by (water, gravel)
    key = jnp.where(keep, partner * ng + jnp.arange(ng, dtype=jnp.int32)[:, None], nw * ng)
    key = jnp.sort(key.reshape(-1))[:flat_capacity]  # nw * ng fits int32 (checked on the host)
    used = key < nw * ng
    w, g = key // ng, key % ng
    e = jnp.arange(flat_capacity, dtype=jnp.int32)
    first_e = jnp.full((nw,), flat_capacity, jnp.int32).at[jnp.where(used, w, nw)].min(e, mode="drop")
    rank = e - first_e[jnp.minimum(w, nw - 1)]
    fits = used & (rank < width)
    idx = jnp.full((nw, width), ng, jnp.int32).at[jnp.where(fits, w, nw), jnp.where(fits, rank, 0)].set(g, mode="drop")
    total = jnp.sum(keep)
    over = jnp.any(used & (rank >= width)) | (total > flat_capacity) | (jnp.max(count) > cell_capacity)
    return idx, over

scene = jdem.load_scene(scaled_scene(5000, "mixed", "float32", neighbor={"skin": 0.00075}))
system, state = scene.system, scene.state
x, radius = state.position, state.particles.radius
ng = system.n_gravel
# a displaced copy with water pushed into the gravel: real wg pairs
rng = np.random.default_rng(4)
xd = np.asarray(x).copy()
lo, hi = xd[:ng].min(0), xd[:ng].max(0)
xd[ng:] = rng.uniform(lo, hi, (system.n_water, 3))
xd = jnp.asarray(xd)
cl = state.nbrs["wg"]
# capacities for the displaced state: water per cell, flat capacity, width
cells, edge = _grid("wg", system)
xs = np.asarray(_shift(xd, system))[ng:]
c = np.clip(np.floor(xs / edge).astype(int), 0, np.asarray(cells) - 1)
wcap = max(2, math.ceil(1.5 * np.bincount(c[:, 0] + cells[0] * (c[:, 1] + cells[1] * c[:, 2])).max()))
gcap = max(2, math.ceil(1.5 * np.bincount((lambda cc: cc[:, 0] + cells[0] * (cc[:, 1] + cells[1] * cc[:, 2]))(np.clip(np.floor(np.asarray(_shift(xd, system))[:ng] / edge).astype(int), 0, np.asarray(cells) - 1))).max()))
W, FLAT = 24, 40000
print("water cell cap", wcap, "gravel cell cap", gcap)
a = jax.jit(nb.cell_search_pairs, static_argnums=(0, 3, 4, 5))("wg", xd, radius, W, gcap, system)
b = jax.jit(wg_from_gravel, static_argnums=(2, 3, 4, 5))(xd, radius, W, wcap, FLAT, system)
def pairs(idx):
    idx = np.asarray(idx)
    return {(i, int(j)) for i, row in enumerate(idx) for j in row if j < ng}
pa, pb = pairs(a[0]), pairs(b[0])
print("displaced: pairs", len(pa), len(pb), "equal", pa == pb, "over", bool(a[1]), bool(b[1]))
fa = nb.flat_pairs(a[0], FLAT, ng)[0]
print("max row", int(np.max(np.sum(np.asarray(b[0]) < ng, 1))))
# timing on the scene's own state with its own capacities
flat_cap = cl.pairs.shape[1]
xs0 = np.asarray(_shift(x, system))[ng:]
c0 = np.clip(np.floor(xs0 / edge).astype(int), 0, np.asarray(cells) - 1)
wcap0 = max(2, math.ceil(1.5 * np.bincount(c0[:, 0] + cells[0] * (c0[:, 1] + cells[1] * c0[:, 2])).max()))
print("timing state: width", cl.idx.shape[1], "gravel cell cap", cl.cell_capacity, "water cell cap", wcap0, "flat", flat_cap)
K = 5
def prog(fn):
    def f(x):
        def body(x, _):
            idx, over = fn(x)
            pairs, _ = nb.flat_pairs(idx, flat_cap, ng)
            return x + 1e-30 * (jnp.sum(pairs) + over).astype(x.dtype), None
        return jax.lax.scan(body, x, None, length=K)[0]
    return jax.jit(f).lower(x).compile()
progs = {"tree": prog(lambda x: nb.cell_search_pairs("wg", x, radius, cl.idx.shape[1], cl.cell_capacity, system)),
         "from gravel": prog(lambda x: wg_from_gravel(x, radius, cl.idx.shape[1], wcap0, flat_cap, system))}
res = {n: [] for n in progs}
for _ in range(5):
    for n, p in progs.items():
        res[n].append(best_of(lambda: jax.block_until_ready(p(x)), 3)[0] / K * 1e6)
print({n: (round(min(v)), round(statistics.median(v))) for n, v in res.items()})
