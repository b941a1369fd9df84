"""Where a cell search's time goes: the search truncated after each stage (T13).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop21/cell_search_parts.py

A copy of the search at 4ed890f's half stencil, with argsort (before the one-key sort), for
"ww" and "wg" of the scaled mixed scene at N = 5,000: stop 0 the sort, 1 + cell starts and
counts, 2 + the stencil gathers, 3 + candidate test and packing, 4 + column selection, 5 all.
Prints the median us per call of each truncation.
"""
import statistics, sys, jax, jax.numpy as jnp, numpy as np
import jdem
from jdem.neighbors import _rows_and_partners, _grid, _shift, HALF_CELLS, NEIGHBOUR_CELLS, stage, pack_rows, select_columns
from jdem.bench.common import best_of
from jdem.bench.scaled import scaled_scene
def part(stop, name, position, radius, width, cell_capacity, system):
    rows, partners = _rows_and_partners(name, system)
    cells, edge = _grid(name, system)
    x = _shift(position, system)
    xr, rr = x[rows], radius[rows]
    xp, rp = x[partners], radius[partners]
    n_p = xp.shape[0]
    shape = jnp.asarray(cells, jnp.int32)
    def cell_of(pos):
        c = jnp.floor(pos / jnp.asarray(edge, pos.dtype)).astype(jnp.int32)
        return jnp.clip(c, 0, shape - 1)
    def linear(c):
        return c[..., 0] + cells[0] * (c[..., 1] + cells[1] * c[..., 2])
    lin = linear(cell_of(xp))
    order = jnp.argsort(lin).astype(jnp.int32)
    if stop == 0:
        return jnp.sum(order)
    n_cells = int(np.prod(cells))
    start = jnp.full((n_cells,), n_p, jnp.int32).at[lin[order]].min(jnp.arange(n_p, dtype=jnp.int32))
    count = jnp.zeros((n_cells,), jnp.int32).at[lin].add(1)
    if stop == 1:
        return jnp.sum(start) + jnp.sum(count)
    half = name == "ww"
    stencil = HALF_CELLS if half else NEIGHBOUR_CELLS
    around = cell_of(xr)[:, None, :] + jnp.asarray(stencil, jnp.int32)[None]
    inside = jnp.all((around >= 0) & (around < shape), -1)
    near_cell = jnp.where(inside, linear(jnp.clip(around, 0, shape - 1)), 0)
    first = start[near_cell]
    held = jnp.where(inside, count[near_cell], 0)
    if stop == 2:
        return jnp.sum(first) + jnp.sum(held)
    k = jnp.arange(cell_capacity, dtype=jnp.int32)
    listed = k[None, None, :] < held[..., None]
    slot = jnp.minimum(first[..., None] + k, n_p - 1)
    partner = jnp.where(listed, order[slot], n_p).reshape(xr.shape[0], -1)
    j = jnp.minimum(partner, n_p - 1)
    d2 = sum((xr[:, None, c] - xp[j, c]) ** 2 for c in range(3))
    reach = rr[:, None] + rp[j] + system.skin
    keep = (partner < n_p) & (d2 < reach * reach)
    if name != "wg":
        above = partner > jnp.arange(xr.shape[0])[:, None]
        own_cell = jnp.arange(partner.shape[1]) < cell_capacity
        keep = keep & (above | ~own_cell[None] if half else above)
    gate = position[0, 0] == position[0, 0]
    (words,) = stage(gate, pack_rows(keep))
    if stop == 3:
        return jnp.sum(words)
    column, found = select_columns(words, width, keep.shape[1])
    if stop == 4:
        return jnp.sum(column) + jnp.sum(found)
    idx = jnp.take_along_axis(jnp.concatenate([partner, jnp.full((xr.shape[0], 1), n_p, jnp.int32)], 1), column, 1)
    return jnp.sum(idx)
scene = jdem.load_scene(scaled_scene(5000, "mixed", "float32", neighbor={"skin": 0.00075}))
system, state = scene.system, scene.state
x, radius = state.position, state.particles.radius
K = 5
def prog(name, stop):
    cl = state.nbrs[name]
    def f(x):
        def body(x, _):
            s = part(stop, name, x, radius, cl.idx.shape[1], cl.cell_capacity, system)
            return x + 1e-30 * s.astype(x.dtype), None
        return jax.lax.scan(body, x, None, length=K)[0]
    return jax.jit(f).lower(x).compile()
progs = {f"{name}{s}": prog(name, s) for name in ("ww", "wg") for s in range(6)}
res = {n: [] for n in progs}
for _ in range(3):
    for n, p in progs.items():
        res[n].append(best_of(lambda: jax.block_until_ready(p(x)), 3)[0] / K * 1e6)
print({n: round(statistics.median(v)) for n, v in res.items()})
