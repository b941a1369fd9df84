"""Cost of one XLA:CPU kernel (thunk) on a small array: a scan of chains of k elementwise ops
kept apart by optimization barriers (each its own fusion)."""
import time, statistics, sys
import jax, jax.numpy as jnp
n = int(sys.argv[1]) if len(sys.argv) > 1 else 570
x0 = jnp.ones((n, 3), jnp.float32)
def chain(k):
    def body(x, _):
        for _ in range(k):
            x = jax.lax.optimization_barrier(x * 1.0000001 + 1e-7)
        return x, None
    return jax.jit(lambda x: jax.lax.scan(body, x, None, length=200)[0]).lower(x0).compile()
progs = {k: chain(k) for k in (1, 20, 80)}
res = {k: [] for k in progs}
for _ in range(7):
    for k, f in progs.items():
        t0 = time.perf_counter(); jax.block_until_ready(f(x0)); res[k].append((time.perf_counter() - t0) / 200 * 1e6)
med = {k: statistics.median(v) for k, v in res.items()}
print(n, {k: round(v, 1) for k, v in med.items()}, "us per kernel %.2f" % ((med[80] - med[20]) / 60))
