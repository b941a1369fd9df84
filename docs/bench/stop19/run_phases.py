"""Where the seed run's wall time goes: jdem.runner.run with the chunk calls, HDF5 writes and
the profile computation timed: python THIS [out.h5]"""
import sys, time, collections, functools
import jax, jdem
from jdem import runner, observe, io, checked
T=collections.Counter()
def timed(mod, name):
    f=getattr(mod,name)
    @functools.wraps(f)
    def g(*a,**k):
        t=time.perf_counter(); r=f(*a,**k); T[name]+=time.perf_counter()-t; return r
    setattr(mod,name,g)
timed(observe,"write_profiles"); timed(runner,"_write_checked"); timed(checked,"call")
for n in ["append","write_restart"]:
    f=getattr(io.RunWriter,n)
    def mk(f,n):
        def g(self,*a,**k):
            t=time.perf_counter(); r=f(self,*a,**k); T[n]+=time.perf_counter()-t; return r
        return g
    setattr(io.RunWriter,n,mk(f,n))
from jdem.scene import load_scene
sc=load_scene("sabo_dam_seed")
res,_=runner.run(sc,sys.argv[1] if len(sys.argv) > 1 else "phases.h5",progress=False)
print(res)
for k,v in T.items(): print(k, round(v,2))
