"""A forced rebuild of the three lists, scanned 10 times in one jit: min and median of 12 calls.
python THIS 570|5000 LABEL"""
import time, sys, glob, gzip, json, collections, re
import jax, jax.numpy as jnp, jdem
from jdem import neighbors
from jdem.scene import load_scene
from jdem.bench.scaled import scaled_scene
n=int(sys.argv[1])
sc = load_scene("sabo_dam_seed") if n==570 else load_scene(scaled_scene(n, "mixed"))
s=sc.system; st=sc.state; K=10
@jax.jit
def run(x, nb):
    def body(c, _):
        x, nb = c
        nb = neighbors.rebuild(nb, x, st.particles.radius, s)
        return (x + 1e-30*nb["gg"].pairs[0,0].astype(x.dtype), nb), None
    return jax.lax.scan(body, (x, nb), None, length=K)[0]
c = run.lower(st.position, st.nbrs).compile()
jax.block_until_ready(c(st.position, st.nbrs))
ts=[]
for r in range(12):
    t=time.perf_counter(); jax.block_until_ready(c(st.position, st.nbrs)); ts.append(time.perf_counter()-t)
print(sys.argv[2], "rebuild us min", round(1e6*min(ts)/K), "median", round(1e6*sorted(ts)[6]/K))
