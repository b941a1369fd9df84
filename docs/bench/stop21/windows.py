"""Tried and dropped (T13): the cell search over windows of three x-adjacent cells (contiguous
in the cell-sorted order), 9 windows (5 for the half stencil) of a window capacity of 1.5 x
the fullest window, against the tree's 27 (14) cells of a cell capacity.

    PYTHONSAFEPATH=1 PYTHONPATH=<tree at 4ed890f> python docs/bench/stop21/windows.py

Scaled mixed scene, N = 5,000, after 200 steps; checks equal pair sets, then times both.
"""
import math, statistics, sys, jax, jax.numpy as jnp, numpy as np
import jdem
from jdem import neighbors as nb
from jdem.neighbors import _rows_and_partners, _grid, _shift, stage, pack_rows, select_columns, cell_order
from jdem.bench.common import best_of
from jdem.bench.scaled import scaled_scene

ROWS_FULL = [(dy, dz) for dz in (-1, 0, 1) for dy in (-1, 0, 1)]
ROWS_HALF = [(0, 0), (1, 0), (-1, 1), (0, 1), (1, 1)]  # own row first (dx 0..+1)

def win_search(name, position, radius, width, window_capacity, system):
    rows, partners = _rows_and_partners(name, system)
    cells, edge = _grid(name, system)
    x = _shift(position, system)
    xr, rr = x[rows], radius[rows]
    xp, rp = x[partners], radius[partners]
    n_p, n_r = xp.shape[0], xr.shape[0]
    shape = jnp.asarray(cells, jnp.int32)
    def cell_of(pos):
        c = jnp.floor(pos / jnp.asarray(edge, pos.dtype)).astype(jnp.int32)
        return jnp.clip(c, 0, shape - 1)
    def linear(c0, c1, c2):
        return c0 + cells[0] * (c1 + cells[1] * c2)
    n_cells = int(np.prod(cells))
    cp = cell_of(xp)
    order, lin_sorted = cell_order(linear(cp[:, 0], cp[:, 1], cp[:, 2]), n_cells)
    count = jnp.zeros((n_cells,), jnp.int32).at[lin_sorted].add(1)
    before = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(count, dtype=jnp.int32)])
    half = name == "ww"
    offs = np.asarray(ROWS_HALF if half else ROWS_FULL, np.int32)
    c = cell_of(xr)
    b = c[:, None, 1] + offs[None, :, 0]
    z = c[:, None, 2] + offs[None, :, 1]
    inside = (b >= 0) & (b < cells[1]) & (z >= 0) & (z < cells[2])
    b, z = jnp.clip(b, 0, cells[1] - 1), jnp.clip(z, 0, cells[2] - 1)
    lo_x = jnp.maximum(c[:, 0] - 1, 0)[:, None]
    if half:
        lo_x = jnp.where(jnp.arange(len(offs)) == 0, c[:, 0:1], lo_x)
    hi_x = jnp.minimum(c[:, 0] + 1, cells[0] - 1)[:, None]
    first = before[linear(lo_x, b, z)]
    end = before[linear(hi_x, b, z) + 1]
    held = jnp.where(inside, end - first, 0)  # (n_r, windows)
    k = jnp.arange(window_capacity, dtype=jnp.int32)
    listed = k[None, None, :] < held[..., None]
    slot = jnp.minimum(first[..., None] + k, n_p - 1)
    partner = jnp.where(listed, order[slot], n_p).reshape(n_r, -1)
    j = jnp.minimum(partner, n_p - 1)
    d2 = sum((xr[:, None, q] - xp[j, q]) ** 2 for q in range(3))
    reach = rr[:, None] + rp[j] + system.skin
    keep = (partner < n_p) & (d2 < reach * reach)
    if name != "wg":
        above = partner > jnp.arange(n_r)[:, None]
        if half:  # j > i only within the row's own cell (window 0, slots before its end)
            own_end = before[linear(c[:, 0], c[:, 1], c[:, 2]) + 1]
            in_own = (jnp.arange(partner.shape[1]) < window_capacity)[None] & (slot.reshape(n_r, -1) < own_end[:, None])
            keep = keep & (above | ~in_own)
        else:
            keep = keep & above
    gate = position[0, 0] == position[0, 0]
    (words,) = stage(gate, pack_rows(keep))
    column, found = select_columns(words, width, keep.shape[1])
    idx = jnp.take_along_axis(jnp.concatenate([partner, jnp.full((n_r, 1), n_p, jnp.int32)], 1), column, 1)
    return idx.astype(jnp.int32), jnp.any(found > width) | jnp.any(held > window_capacity)

def fullest_window(name, position, system):
    _, partners = _rows_and_partners(name, system)
    cells, edge = _grid(name, system)
    x = np.asarray(_shift(position, system))[partners]
    c = np.clip(np.floor(x / edge).astype(int), 0, np.asarray(cells) - 1)
    grid = np.zeros(cells, int)
    np.add.at(grid, tuple(c.T), 1)
    pad = np.pad(grid, ((1, 1), (0, 0), (0, 0)))
    win = pad[:-2] + pad[1:-1] + pad[2:]
    return int(win.max())

scene = jdem.load_scene(scaled_scene(5000, "mixed", "float32", neighbor={"skin": 0.00075}))
system, params = scene.system, scene.params
from jdem.integrate import compiled_step
state = scene.state
st = compiled_step(system)
for _ in range(200):
    state = st(state, params)
x, radius = state.position, state.particles.radius
K = 5
W = {}
for name, cl in state.nbrs.items():
    fw = fullest_window(name, x, system)
    W[name] = max(2, math.ceil(1.5 * fw))
    print(name, "cell cap", cl.cell_capacity, "-> slots", (14 if name == "ww" else 27) * cl.cell_capacity,
          "fullest window", fw, "W", W[name], "-> slots", (5 if name == "ww" else 9) * W[name])
for name, cl in state.nbrs.items():
    a = jax.jit(nb.cell_search_pairs, static_argnums=(0, 3, 4, 5))(name, x, radius, cl.idx.shape[1], cl.cell_capacity, system)
    b = jax.jit(win_search, static_argnums=(0, 3, 4, 5))(name, x, radius, cl.idx.shape[1], W[name], system)
    pad = nb.pad_value(name, system)
    def pairs(idx):
        idx = np.asarray(idx)
        s = [(i, int(j)) for i, row in enumerate(idx) for j in row if j < pad]
        return s
    pa, pb = pairs(a[0]), pairs(b[0])
    if name != "wg":
        pa, pb = [tuple(sorted(p)) for p in pa], [tuple(sorted(p)) for p in pb]
    print(name, "same pair set", set(pa) == set(pb), len(pa), len(pb), len(set(pb)), "over", bool(a[1]), bool(b[1]))
def prog(name, fn, cap):
    cl = state.nbrs[name]
    def f(x):
        def body(x, _):
            idx, over = fn(name, x, radius, cl.idx.shape[1], cap, system)
            return x + 1e-30 * (jnp.sum(idx) + over).astype(x.dtype), None
        return jax.lax.scan(body, x, None, length=K)[0]
    return jax.jit(f).lower(x).compile()
progs = {}
for name, cl in state.nbrs.items():
    progs[name + " cells"] = prog(name, nb.cell_search_pairs, cl.cell_capacity)
    progs[name + " windows"] = prog(name, win_search, W[name])
res = {n: [] for n in progs}
for _ in range(4):
    for n, p in progs.items():
        res[n].append(best_of(lambda: jax.block_until_ready(p(x)), 3)[0] / K * 1e6)
print({n: (round(min(v)), round(statistics.median(v))) for n, v in res.items()})
