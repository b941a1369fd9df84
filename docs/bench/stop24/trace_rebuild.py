"""Kernel times of neighbors.rebuild of the lists given (e.g. ww, or gg+gw+wg+ww), seed
scaled to N after 10 frames, from a jax.profiler trace (T16).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python docs/bench/stop24/trace_rebuild.py 5000 ww
"""

import sys

import jax
from kernels import profile

import jdem
from jdem import neighbors
from jdem.bench.speed import build

N = int(sys.argv[1])
names = sys.argv[2].split("+")
scene, _ = build({"scene": "seed", "n": N, "precision": "float32", "steps": 200})
state, _ = jdem.compiled_rollout(scene.system, 10)(scene.state, scene.params)
x, r, lists = state.position, state.particles.radius, state.nbrs
sub = {k: lists[k] for k in names}
P = 20


def many(arg):
    s, x, r = arg

    def body(c, i):
        out = neighbors.rebuild(s, x + 1e-9 * i, r, scene.system)
        return c + sum(o.pairs[1, 0] + o.idx[0, 0] for o in out.values()), None

    return jax.lax.scan(body, 0, jax.numpy.arange(P))[0]


f = jax.jit(many).lower((sub, x, r)).compile()
us, times, kinds = profile(f, (sub, x, r), P, "/tmp/trace_rebuild_" + sys.argv[2])
print(f"N={N} {sys.argv[2]}: {us:.0f} us per rebuild")
for k, t in times.most_common(15):
    print(f"  {t:7.1f} {kinds[k]} {k}")
