"""Variant for rollout_pairs.py, on a tree with staged_walls.patch applied (the gravel-wall
law's forces and torques staged before the particle sums; tried and dropped, T15): the same
law without its gate, so unstaged, as in the tree.

    git worktree add /tmp/wt-sw HEAD && git -C /tmp/wt-sw apply docs/bench/stop23/staged_walls.patch
    PYTHONSAFEPATH=1 PYTHONPATH=/tmp/wt-sw:/tmp/wt-sw/docs/bench/stop23 \
        python rollout_pairs.py seed 570 2000 6 unstaged_walls
"""

from jdem import forces

STAGED = forces._gravel_walls


def _unstaged(*args):
    return STAGED(*args[:10])  # the eleventh, the gate, dropped


def use(on):
    forces._gravel_walls = _unstaged if on else STAGED
