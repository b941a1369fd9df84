"""docs/bench/stop21/rebuild_in_step.py's two programs (10 plain steps; 10 steps each
rebuilding) built with neighbour module A (default old_neighbors, see old_neighbors.sh) and with
the tree's, in one process, alternating; checks the four programs' final states (T16).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop24 \
        python docs/bench/stop24/step_ab.py 5000 16 [A]
"""

import importlib
import os
import statistics
import sys

import jax

import jdem
from jdem import integrate, neighbors
from jdem.bench.common import best_of
from jdem.bench.scaled import scaled_scene
from jdem.integrate import compiled_step, make_step

N = int(sys.argv[1])
ROUNDS = int(sys.argv[2])
K = 10
A = importlib.import_module(sys.argv[3] if len(sys.argv) > 3 else "old_neighbors")
if N == 570:
    scene = jdem.load_scene("sabo_dam_seed")
else:
    scene = jdem.load_scene(scaled_scene(N, "mixed", "float32", neighbor={"skin": 0.00075}))
system, params = scene.system, scene.params
stepped = compiled_step(system)
state = scene.state
for _ in range(200):
    state = stepped(state, params)


def program(mod, forced):
    integrate.neighbors = mod
    step = make_step(system)

    def body(s, _):
        if forced:
            s = s.replace(nbrs=neighbors.force_rebuild(s.nbrs))
        return step(s, params), None

    out = jax.jit(lambda s: jax.lax.scan(body, s, None, length=K)[0]).lower(state).compile()
    integrate.neighbors = neighbors
    return out


progs = {
    (m, f): program(mod, f) for m, mod in (("A", A), ("tree", neighbors)) for f in (False, True)
}
outs = {k: p(state) for k, p in progs.items()}
for f in (False, True):
    a, b = outs[("A", f)], outs[("tree", f)]
    same = all(
        bool((x == y).all())
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True)
    )
    print("rebuilding" if f else "plain", "states after", K, "steps identical:", same)
res = {k: [] for k in progs}
for _ in range(ROUNDS):
    for k, p in progs.items():
        res[k].append(best_of(lambda p=p: jax.block_until_ready(p(state)), 5)[0] / K * 1e6)
med = {k: statistics.median(v) for k, v in res.items()}
for m in ("A", "tree"):
    st, rb = med[(m, False)], med[(m, True)]
    print(
        f"N={system.n} {m:4}: step min {min(res[(m, False)]):.0f} median {st:.0f}, "
        f"rebuilding step min {min(res[(m, True)]):.0f} median {rb:.0f} us; "
        f"rebuild {rb - st:.0f} us = {(rb - st) / st:.2f} steps"
    )
print(
    "rebuild A / tree: "
    f"{(med[('A', True)] - med[('A', False)]) / (med[('tree', True)] - med[('tree', False)]):.3f}; "
    f"load {os.getloadavg()[0]:.1f}"
)
