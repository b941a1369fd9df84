"""docs/bench/stop23/rollout_pairs.py variant for cond_kept.patch (T16, tried and dropped): stop
23's rebuild step, every list leaf and the whole history through the cond. Apply the patch
first ("tree" is then the patched form), e.g.

    git apply docs/bench/stop24/cond_kept.patch
    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop24 \
        python docs/bench/stop23/rollout_pairs.py gravel 5000 200 30 cond_all box
"""

import jax

from jdem import integrate, neighbors

PATCHED = integrate._update_lists


def _all_through(nbrs, history, x, radius, system, axis_name=None, gate=None):
    keys = [k for k in history if k.startswith("gg")]

    def rebuild(args):
        old, h = args
        new = neighbors.rebuild(old, x, radius, system, gate)
        remapped = {
            k: neighbors.remap_history(h[k], old["gg"].idx, new["gg"].idx, system.n_gravel)
            for k in keys
        }
        return new, {**h, **remapped}

    x = jax.lax.stop_gradient(x)
    stale = integrate._across(neighbors.stale(nbrs, x, system), axis_name)
    return jax.lax.cond(stale, rebuild, lambda args: args, (nbrs, history))


def use(on):
    integrate._update_lists = _all_through if on else PATCHED
