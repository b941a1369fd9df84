"""Per-step cost of the same steps in differently structured chunk programs, in one process,
alternating: the runner's chunk ("while": frame cond + priming pass), a bare while loop, the
frame cond alone, the priming pass alone. python THIS [N COMPOSITION] (default: the seed scene)"""
import time, sys
import jax, jax.numpy as jnp, jdem
import jdem.integrate as I
from jdem.scene import load_scene
from jdem.bench.scaled import scaled_scene
sc = load_scene(scaled_scene(int(sys.argv[1]), sys.argv[2])) if len(sys.argv) > 1 else load_scene("sabo_dam_seed")
s=sc.system
warm = jax.jit(I.make_chunk(s, 1)).lower(sc.state, sc.params, 1).compile()(sc.state, sc.params, 1)[0]
step = I.make_step(s)
def while_noprime(state, params, count):
    def fs(st):
        return jax.lax.while_loop(lambda c: c[0] < s.stride, lambda c: (c[0] + 1, step(c[1], params)), (jnp.asarray(0, jnp.int32), st))[1]
    def body(q, i):
        q = fs(q)
        return q, I._frame(q, params)
    return jax.lax.scan(body, state, jnp.arange(2))
def noprime_cond(state, params, count):
    def fs(st, params):
        return jax.lax.while_loop(lambda c: c[0] < s.stride, lambda c: (c[0] + 1, step(c[1], params)), (jnp.asarray(0, jnp.int32), st))[1]
    def body(q, i):
        q = jax.lax.cond(i < count, fs, lambda q, _: q, q, params)
        return q, I._frame(q, params)
    return jax.lax.scan(body, state, jnp.arange(2))
def prime_nocond(state, params, count):
    def fs(st):
        def body(c):
            i, primed, q = c
            return i + primed.astype(i.dtype), jnp.asarray(True), step(q, params, ~primed)
        return jax.lax.while_loop(lambda c: c[0] < s.stride, body, (jnp.asarray(0, jnp.int32), st.step != 0, st))[2]
    def body(q, i):
        q = fs(q)
        return q, I._frame(q, params)
    return jax.lax.scan(body, state, jnp.arange(2))
progs = {"while": jax.jit(I.make_chunk(s, 2)), "while_noprime": jax.jit(while_noprime), "noprime_cond": jax.jit(noprime_cond), "prime_nocond": jax.jit(prime_nocond)}
progs = {k: v.lower(warm, sc.params, 2).compile() for k, v in progs.items()}
res = {k: [] for k in progs}
for r in range(6):
    for k, c in progs.items():
        t = time.perf_counter(); out = c(warm, sc.params, 2); jax.block_until_ready(out); res[k].append(time.perf_counter() - t)
for k, v in res.items(): print(k, "us/step", [round(1e6 * x / (2*s.stride), 1) for x in v])
