"""Lower and compile time of the seed chunk with and without the separate step-0 prime
(run on 747375d, where the chunk still called prime_at_start): python THIS prime|noprime"""
import time, sys, os
import jax, jdem
import jdem.integrate as I
if sys.argv[1]=="noprime":
    I.prime_at_start = lambda s,p,system: s
from jdem.scene import load_scene
sc = load_scene("sabo_dam_seed")
s=sc.system
r = jax.jit(I.make_chunk(s, s.chunk_frames))
t=time.perf_counter(); low = r.lower(sc.state, sc.params, s.chunk_frames); t1=time.perf_counter()
c = low.compile(); t2=time.perf_counter()
print(sys.argv[1], f"lower {t1-t:.2f} compile {t2-t1:.2f}", c.as_text().count(" fusion("))
