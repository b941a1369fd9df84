"""argsort against a sort of one int32 key, cell x n + index (T13): 3,947 cells in [0, 257,640).

    PYTHONSAFEPATH=1 python docs/bench/stop21/sort_ab.py
"""
import statistics, jax, jax.numpy as jnp, numpy as np
from jdem.bench.common import best_of
rng = np.random.default_rng(0)
n, ncell = 3947, 257640
lin = jnp.asarray(rng.integers(0, ncell, n), jnp.int32)
K = 20
def v_argsort(l):
    return jnp.argsort(l).astype(jnp.int32)
def v_argsort_unstable(l):
    return jnp.argsort(l, stable=False).astype(jnp.int32)
def v_keysort(l):
    key = l * n + jnp.arange(n, dtype=jnp.int32)
    return (jnp.sort(key) % n).astype(jnp.int32)
def v_laxsort(l):
    return jax.lax.sort((l, jnp.arange(n, dtype=jnp.int32)), num_keys=1, is_stable=False)[1]
def prog(f):
    def g(l):
        def body(l, _):
            o = f(l)
            return l + (jnp.sum(o) % 2), None
        return jax.lax.scan(body, l, None, length=K)[0]
    return jax.jit(g).lower(lin).compile()
ref = np.asarray(v_argsort(lin))
for name, f in [("argsort", v_argsort), ("unstable", v_argsort_unstable), ("keysort", v_keysort), ("laxsort", v_laxsort)]:
    o = np.asarray(jax.jit(f)(lin)); print(name, "same", np.array_equal(np.asarray(lin)[o], np.asarray(lin)[ref]), np.array_equal(o, ref))
progs = {n: prog(f) for n, f in [("argsort", v_argsort), ("unstable", v_argsort_unstable), ("keysort", v_keysort), ("laxsort", v_laxsort)]}
res = {k: [] for k in progs}
for _ in range(5):
    for k, p in progs.items():
        res[k].append(best_of(lambda: jax.block_until_ready(p(lin)), 5)[0] / K * 1e6)
print({k: round(statistics.median(v)) for k, v in res.items()})
