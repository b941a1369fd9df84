"""The flat pair list: one scatter per slot (the tree at 68e04a8) against one mark per row and a
running sum (prefix_flat, what jdem.neighbors.flat_pairs now does), 3,947 compacted rows of 12
(T13).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree at 68e04a8> python docs/bench/stop21/flat_ab.py
"""
import statistics, jax, jax.numpy as jnp, numpy as np
from jdem import neighbors
from jdem.bench.common import best_of
rng = np.random.default_rng(0)
n, C, pad, cap = 3947, 12, 3947, 11948
cnt = rng.integers(0, 6, n)
idx = np.full((n, C), pad, np.int32)
for r in range(n):
    idx[r, :cnt[r]] = np.sort(rng.choice(n, cnt[r], replace=False))
idx = jnp.asarray(idx)
def prefix_flat(idx, capacity, pad):
    n_rows, width = idx.shape
    count = jnp.sum(idx < pad, 1, dtype=jnp.int32)
    start = jnp.cumsum(count) - count
    marker = jnp.zeros((capacity,), jnp.int32).at[start].add(1, mode="drop")
    row = jnp.cumsum(marker) - 1
    e = jnp.arange(capacity, dtype=jnp.int32)
    col = e - start[row]
    used = e < start[-1] + count[-1]
    slot = jnp.where(used, row * width + col, n_rows * width)
    partner = jnp.where(used, idx.reshape(-1)[jnp.minimum(slot, n_rows * width - 1)], pad)
    rowo = jnp.where(used, row, n_rows)
    pairs = jnp.stack([rowo, partner, slot]).astype(jnp.int32)
    return pairs, jnp.sum(count) > capacity
K = 10
def scanned(f):
    def g(idx):
        def body(i, _):
            p, o = f(i, cap, pad)
            return jnp.minimum(i + (jnp.sum(p) + o.astype(jnp.int32)) % 2, pad), None
        return jax.lax.scan(body, idx, None, length=K)[0]
    return jax.jit(g).lower(idx).compile()
a = jax.jit(neighbors.flat_pairs, static_argnums=(1, 2))(idx, cap, pad)
b = jax.jit(prefix_flat, static_argnums=(1, 2))(idx, cap, pad)
print("equal", all(np.array_equal(x, y) for x, y in zip(a, b)))
progs = {"tree": scanned(neighbors.flat_pairs), "prefix": scanned(prefix_flat)}
res = {k: [] for k in progs}
for _ in range(5):
    for k, p in progs.items():
        res[k].append(best_of(lambda: jax.block_until_ready(p(idx)), 5)[0] / K * 1e6)
print({n: (round(min(v)), round(statistics.median(v))) for n, v in res.items()})
