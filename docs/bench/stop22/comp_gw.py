"""Compile seconds and call time [us] of ways to build the "gw" flat list on the scaled
gravel scene (docs/PERFORMANCE.md T14): v0 an empty call (dispatch), v5 row starts by cumsum
and in-row ranks then one scatter (entries only), v7 ``neighbors.wall_pairs`` unstaged, v7b
with the scatter's result staged, v7c with the row starts staged too (adopted). The earlier
rounds (logged in T14) also timed the compacted rows + ``flat_pairs`` and one cumsum over
all entries; those variants were removed when ``wall_search`` lost its width argument.

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python comp_gw.py N
"""
import sys
import time

import jax
import jax.numpy as jnp

from jdem import neighbors
from jdem.bench import speed
from jdem.geometry import plane_distance

scene, _ = speed.build({"scene": "gravel", "n": int(sys.argv[1]), "precision": "float32", "steps": 200})
system, s = scene.system, scene.state
ng, K = system.n_gravel, len(system.planes)
cap = s.nbrs["gw"].pairs.shape[1]
x, r = s.position, s.particles.radius
def t(f):
    t0 = time.perf_counter(); c = jax.jit(f).lower(x, r).compile(); dt = time.perf_counter() - t0
    jax.block_until_ready(c(x, r)); t1 = time.perf_counter()
    for _ in range(200): out = c(x, r)
    jax.block_until_ready(out)
    return round(dt, 2), round((time.perf_counter() - t1) / 200 * 1e6, 1)
def near(x, r):
    gap, _ = plane_distance(x[:ng], system.planes)
    return gap < r[:ng, None] + system.skin
def v2(x, r):
    flat = near(x, r).reshape(-1)
    rank = jnp.cumsum(flat.astype(jnp.int32)) - 1
    e = jnp.full((cap,), ng * K, jnp.int32).at[jnp.where(flat, rank, cap)].set(jnp.arange(ng * K, dtype=jnp.int32), mode="drop")
    return e, rank[-1] + 1 > cap
def v3(x, r):
    flat = near(x, r).reshape(-1)
    (e,) = jnp.nonzero(flat, size=cap, fill_value=ng * K)
    return e, jnp.sum(flat) > cap
def v5(x, r):
    m = near(x, r)
    count = jnp.sum(m, 1, dtype=jnp.int32)
    start = jnp.cumsum(count) - count
    within, _ = neighbors._exclusive_prefix(m.astype(jnp.int32))
    target = jnp.where(m, start[:, None] + within, cap).reshape(-1)
    e = jnp.full((cap,), ng * K, jnp.int32).at[target].set(jnp.arange(ng * K, dtype=jnp.int32), mode="drop")
    return e, start[-1] + count[-1] > cap
def v6(x, r):
    m = near(x, r).reshape(-1)
    key = jnp.sort(jnp.where(m, jnp.arange(ng * K, dtype=jnp.int32), ng * K))[:cap]
    return key, jnp.sum(m) > cap
def v7(x, r):
    return neighbors.wall_pairs(neighbors.wall_search(x, r, system), cap)
from jdem.staging import stage


def v7b(x, r):
    idx = neighbors.wall_search(x, r, system)
    n_rows, k = idx.shape
    listed = idx < k
    within, count = neighbors._exclusive_prefix(listed.astype(jnp.int32))
    start = jnp.cumsum(count) - count
    target = jnp.where(listed, start[:, None] + within, cap).reshape(-1)
    every = jnp.arange(n_rows * k, dtype=jnp.int32)
    slot = jnp.full((cap,), n_rows * k, jnp.int32).at[target].set(every, mode="drop")
    (slot,) = stage(x[0, 0] == x[0, 0], slot)
    used = slot < n_rows * k
    pairs = jnp.stack([jnp.where(used, slot // k, n_rows), jnp.where(used, slot % k, k), slot])
    return pairs, jnp.sum(count) > cap
def v7c(x, r):
    idx = neighbors.wall_search(x, r, system)
    n_rows, k = idx.shape
    listed = idx < k
    within, count = neighbors._exclusive_prefix(listed.astype(jnp.int32))
    start = jnp.cumsum(count) - count
    (start,) = stage(x[0, 0] == x[0, 0], start)
    target = jnp.where(listed, start[:, None] + within, cap).reshape(-1)
    every = jnp.arange(n_rows * k, dtype=jnp.int32)
    slot = jnp.full((cap,), n_rows * k, jnp.int32).at[target].set(every, mode="drop")
    (slot,) = stage(x[0, 0] == x[0, 0], slot)
    used = slot < n_rows * k
    pairs = jnp.stack([jnp.where(used, slot // k, n_rows), jnp.where(used, slot % k, k), slot])
    return pairs, jnp.sum(count) > cap
def v8(x, r):
    return near(x, r)
def v0(x, r):
    return x[0, 0] + 1
print("ng", ng, "cap", cap)
for _ in range(2):
    print({n: t(f) for n, f in (("v0", v0), ("v5", v5), ("v7", v7), ("v7b", v7b), ("v7c", v7c))})
