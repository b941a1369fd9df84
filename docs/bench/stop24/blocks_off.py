"""docs/bench/stop23/rollout_pairs.py variant: the flat lists' laws on the whole allocation,
one block (T16; "tree" is then the blocked law).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop24 \
        python docs/bench/stop23/rollout_pairs.py gravel 5000 200 8 blocks_off box
"""

from jdem import staging

ON = staging.BLOCK


def use(on):
    staging.BLOCK = 10**9 if on else ON
