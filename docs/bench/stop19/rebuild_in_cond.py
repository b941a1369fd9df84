"""A rebuild of the three lists scanned 10 times in one jit, three ways: at the top of the scan
body, inside a lax.cond (as in the step), inside a while_loop of 0/1 trips; same lists.
python THIS 570|5000"""
import time, sys
import jax, jax.numpy as jnp, jdem
from jdem import neighbors
from jdem.scene import load_scene
from jdem.bench.scaled import scaled_scene
n=int(sys.argv[1])
sc = load_scene("sabo_dam_seed") if n==570 else load_scene(scaled_scene(n, "mixed"))
s=sc.system; st=sc.state; K=10; r=st.particles.radius
def mk(kind):
    @jax.jit
    def run(x, nb):
        def body(c, _):
            x, nb = c
            if kind == "top":
                nb = neighbors.rebuild(nb, x, r, s)
            elif kind == "cond":
                nb = jax.lax.cond(x[0, 0] == x[0, 0], lambda nb: neighbors.rebuild(nb, x, r, s), lambda nb: nb, nb)
            else:  # while with 0/1 trips
                nb = jax.lax.while_loop(lambda c: c[0], lambda c: (jnp.asarray(False), neighbors.rebuild(c[1], x, r, s)), (x[0, 0] == x[0, 0], nb))[1]
            return (x + 1e-30*nb["gg"].pairs[0,0].astype(x.dtype), nb), None
        return jax.lax.scan(body, (x, nb), None, length=K)[0]
    return run.lower(st.position, st.nbrs).compile()
progs = {k: mk(k) for k in ("top", "cond", "while")}
out = {k: jax.block_until_ready(c(st.position, st.nbrs)) for k, c in progs.items()}
import numpy as np
print("same", all(np.array_equal(out["top"][1][k].pairs, out[v][1][k].pairs) for v in ("cond","while") for k in out["top"][1]))
res = {k: [] for k in progs}
for rep in range(8):
    for k, c in progs.items():
        t=time.perf_counter(); jax.block_until_ready(c(st.position, st.nbrs)); res[k].append(time.perf_counter()-t)
for k, v in res.items(): print(n, k, "rebuild us min", round(1e6*min(v)/K), "median", round(1e6*sorted(v)[4]/K))
