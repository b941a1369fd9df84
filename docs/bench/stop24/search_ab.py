"""The cell search of two neighbour modules, alternating in one process (T16): checks that both
give identical rows and overflow flags, then times each list's search and the rebuild of every
list ("all": neighbors.rebuild, flat lists included), P = 20 per call.

    bash docs/bench/stop24/old_neighbors.sh   # stop 23's module, as old_neighbors
    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop24 \
        python docs/bench/stop24/search_ab.py 5000 8 [A [B]]

A defaults to old_neighbors, B to the tree's jdem.neighbors; the seed scaled to N (cell lists),
state after 10 frames. Prints best / median µs per search and the ratio of the medians.
"""

import importlib
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jdem
from jdem.bench.speed import build

old = importlib.import_module(sys.argv[3] if len(sys.argv) > 3 else "old_neighbors")
new = importlib.import_module(sys.argv[4] if len(sys.argv) > 4 else "jdem.neighbors")

N = int(sys.argv[1])
ROUNDS = int(sys.argv[2])
P = 20
scene, _ = build({"scene": "seed", "n": N, "precision": "float32", "steps": 200})
system = scene.system
state, _ = jdem.compiled_rollout(system, 10)(scene.state, scene.params)
x, r, lists = state.position, state.particles.radius, state.nbrs
progs = {}
for name in ("gg", "wg", "ww"):
    cl = lists[name]
    w, cap = cl.idx.shape[1], cl.cell_capacity
    for tag, mod in (("old", old), ("new", new)):

        def many(x, mod=mod, name=name, w=w, cap=cap):
            def body(c, i):
                idx, over = mod.cell_search_pairs(name, x + 1e-9 * i, r, w, cap, system)
                return c + idx[0, 0] + over, None

            return jax.lax.scan(body, 0, jnp.arange(P))[0]

        progs[(name, tag)] = jax.jit(many).lower(x).compile()
        one = jax.jit(
            lambda x, mod=mod, name=name, w=w, cap=cap: mod.cell_search_pairs(
                name, x, r, w, cap, system
            )
        )
        progs[(name, tag, "one")] = one(x)
    a, b = progs[(name, "old", "one")], progs[(name, "new", "one")]
    same = np.array_equal(np.asarray(a[0]), np.asarray(b[0])) and bool(a[1]) == bool(b[1])
    print(name, "rows identical:", same, "overflow", bool(a[1]), bool(b[1]), flush=True)
for tag, mod in (("old", old), ("new", new)):

    def rebuilds(x, mod=mod):
        def body(c, i):
            out = mod.rebuild(lists, x + 1e-9 * i, r, system)
            return c + sum(o.pairs[1, 0] + o.idx[0, 0] + o.overflow for o in out.values()), None

        return jax.lax.scan(body, 0, jnp.arange(P))[0]

    progs[("all", tag)] = jax.jit(rebuilds).lower(x).compile()
times = {k: [] for k in progs if len(k) == 2}
for _ in range(ROUNDS):
    for k in times:
        jax.block_until_ready(progs[k](x))
        t0 = time.perf_counter()
        jax.block_until_ready(progs[k](x))
        times[k].append(1e6 * (time.perf_counter() - t0) / P)
for name in ("gg", "wg", "ww", "all"):
    o, n_ = times[(name, "old")], times[(name, "new")]
    print(
        f"N={N} {name}: old {min(o):.0f}/{statistics.median(o):.0f}  "
        f"new {min(n_):.0f}/{statistics.median(n_):.0f} us (best/median)"
        f"  old/new median {statistics.median(o) / statistics.median(n_):.3f}",
        flush=True,
    )
