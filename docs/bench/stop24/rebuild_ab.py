"""neighbors.rebuild of every list, module A (default old_neighbors, see old_neighbors.sh)
against the tree's, alternating in one process, P = 20 rebuilds per call (T16).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop24 \
        python docs/bench/stop24/rebuild_ab.py 5000 12 [A]
"""

import importlib
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp

import jdem
from jdem import neighbors
from jdem.bench.speed import build

A = importlib.import_module(sys.argv[3] if len(sys.argv) > 3 else "old_neighbors")
N = int(sys.argv[1])
ROUNDS = int(sys.argv[2])
P = 20
scene, _ = build({"scene": "seed", "n": N, "precision": "float32", "steps": 200})
system = scene.system
state, _ = jdem.compiled_rollout(system, 10)(scene.state, scene.params)
x, r, lists = state.position, state.particles.radius, state.nbrs
progs = {}
for tag, mod in (("A", A), ("tree", neighbors)):

    def many(x, mod=mod):
        def body(c, i):
            out = mod.rebuild(lists, x + 1e-9 * i, r, system)
            return c + sum(o.pairs[1, 0] + o.idx[0, 0] + o.overflow for o in out.values()), None

        return jax.lax.scan(body, 0, jnp.arange(P))[0]

    progs[tag] = jax.jit(many).lower(x).compile()
t = {k: [] for k in progs}
for _ in range(ROUNDS):
    for k, p in progs.items():
        jax.block_until_ready(p(x))
        t0 = time.perf_counter()
        jax.block_until_ready(p(x))
        t[k].append(1e6 * (time.perf_counter() - t0) / P)
m = {k: statistics.median(v) for k, v in t.items()}
print(
    f"N={N} rebuild of all lists: A {min(t['A']):.0f}/{m['A']:.0f}, "
    f"tree {min(t['tree']):.0f}/{m['tree']:.0f} us (best/median); "
    f"A/tree {m['A'] / m['tree']:.3f}; load {os.getloadavg()[0]:.1f}"
)
