"""ab_step.py variant (docs/bench/stop20/ab_step.py): the gravel-wall law on every
(particle, plane) entry, as before stop 22, in place of the "gw" list's entries.

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop22 \
        python <tree>/docs/bench/stop20/ab_step.py dense_walls gravel 570

"tree" is then the listed law, "variant" the dense one. The dense forces go through the
step's one segment sum (one row per particle) where the old code added them directly; the
variant's rebuild passes the "gw" list through unchanged (it is not used), so the variant
pays neither the list's rebuild nor its law.
"""

import jax.numpy as jnp

from jdem import forces, integrate, neighbors
from jdem.geometry import plane_distance

LISTED = forces._gravel_walls
REBUILD = neighbors.rebuild


def _rebuild_without_walls(lists, position, radius, system):
    rest = {name: cl for name, cl in lists.items() if name != neighbors.WALLS}
    out = REBUILD(rest, position, radius, system)
    return {name: out.get(name, cl) for name, cl in lists.items()}


def _dense(x, v, w, p, history, nbrs, cp, params, system, sums):
    ng = system.n_gravel
    gap, n = plane_distance(x[:ng], system.planes)
    f, t, hist = forces._gravel_fixed(gap, n, x, v, w, p, history, cp, params, system)
    own = jnp.arange(ng, dtype=jnp.int32)
    sums.add("force", f.sum(1), own)
    if t is not None:
        sums.add("torque", t.sum(1), own)
    return -f.sum(0), hist


def use(on):
    forces._gravel_walls = _dense if on else LISTED
    integrate.neighbors.rebuild = _rebuild_without_walls if on else REBUILD
