"""rollout_pairs.py variant: each step's contact history written in place into the carried
(n, C, 3) arrays, instead of into a fresh zero array (docs/PERFORMANCE.md T15, tried and
dropped).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop23 \
        python rollout_pairs.py gravel 570 2000 8 inplace_history

"tree" is then the fresh zero array, "variant" the in-place update. Unlisted slots keep
their values. For the "gg" rows those are the zeros the rebuild's remap writes, so the run
is bit-identical (checked over 4,000 steps of the gravel dam at N = 570). For the "gw"
entries an adopted version would also zero, at each rebuild, the entries the new list drops;
this timing variant leaves that out (its entries are out of contact when dropped).
"""

from jdem import forces

ZERO_BASED = forces._slot_scatter


def _in_place(values, slot, old):
    if values is None:
        return None
    return old.reshape(-1, old.shape[-1]).at[slot].set(values, mode="drop").reshape(old.shape)


def use(on):
    forces._slot_scatter = _in_place if on else ZERO_BASED
