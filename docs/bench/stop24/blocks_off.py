"""docs/bench/stop23/rollout_pairs.py and two_forms.py variant: the flat lists' laws on the
whole allocation (staging.WHOLE above every list; T16: "tree" is then the listed prefix).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree>:<tree>/docs/bench/stop24 \
        python docs/bench/stop23/rollout_pairs.py gravel 5000 200 8 blocks_off box
"""

from jdem import staging

ON = staging.WHOLE


def use(on):
    staging.WHOLE = 10**9 if on else ON
