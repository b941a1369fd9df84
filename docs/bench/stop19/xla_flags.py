"""Lower and compile time of the seed chunk and its us/step over frames 2-4, under the XLA flags
given in XLA_FLAGS (stop 19 tried: --xla_cpu_use_thunk_runtime=false,
--xla_llvm_disable_expensive_passes=true, --xla_backend_optimization_level=1,
--xla_cpu_parallel_codegen_split_count=2, --xla_cpu_enable_concurrency_optimized_scheduler=false,
--xla_cpu_prefer_vector_width=256, --xla_cpu_multi_thread_eigen=false; keep
--xla_cpu_experimental_ynn_fusion_type= in XLA_FLAGS, as jdem sets it)."""
import time, sys, os
import jax, jdem
from jdem.scene import load_scene
from jdem.integrate import compiled_chunk
sc = load_scene("sabo_dam_seed")
s=sc.system
r = compiled_chunk(s, s.chunk_frames)
t=time.perf_counter(); low = r.lower(sc.state, sc.params, s.chunk_frames); t1=time.perf_counter()
c = low.compile(); t2=time.perf_counter()
st = sc.state
new, fr = c(st, sc.params, 2); jax.block_until_ready(new)
ts=[]
for k in range(3):
    t3=time.perf_counter(); new, fr = c(new, sc.params, 3); jax.block_until_ready(new); ts.append(time.perf_counter()-t3)
steps = 3*s.stride
print(os.environ.get("XLA_FLAGS"), f"lower {t1-t:.2f} compile {t2-t1:.2f} us/step {[round(1e6*x/steps) for x in ts]}")
