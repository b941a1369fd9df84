"""Seed chunk us/step (frame 2, best and median of 5) with pieces removed:
python THIS base|nohealth|noupdate|nostale"""
import time, sys, os
import jax, jax.numpy as jnp, jdem
import jdem.integrate as I
from jdem import neighbors
mode=sys.argv[1]
if "nohealth" in mode:
    I._health = lambda state, x, v, system: state.health
if "nostale" in mode:
    neighbors.stale = lambda lists, position, system: jnp.asarray(False)
if "noupdate" in mode:
    I._update_lists = lambda nbrs, history, x, radius, system, axis_name=None, gate=None: (
        nbrs, history)
from jdem.scene import load_scene
sc = load_scene("sabo_dam_seed")
s=sc.system
c = jax.jit(I.make_chunk(s, s.chunk_frames)).lower(sc.state, sc.params, s.chunk_frames).compile()
new, fr = c(sc.state, sc.params, 1); jax.block_until_ready(new)
ts=[]
for k in range(5):
    t3=time.perf_counter(); n2, fr = c(new, sc.params, 1); jax.block_until_ready(n2); ts.append(time.perf_counter()-t3)
print(mode, "us/step best", round(1e6*min(ts)/s.stride,1), "median", round(1e6*sorted(ts)[2]/s.stride,1))
