#!/bin/bash
# rebuild_in_step.py on two trees, one process after the other, PAIRS times (T13):
#   bash docs/bench/stop21/ab_trees.sh N ROUNDS PAIRS BEFORE_TREE AFTER_TREE
# e.g. after `git worktree add /tmp/wt-b 68e04a8`: ab_trees.sh 5000 8 2 /tmp/wt-b "$PWD"
# The logs ab5k_*.txt and ab570_final.txt of this folder are its output (trees: 68e04a8 and
# this stop's commits 4ed890f (half stencil, sort, flat list) and 2f615cc (one gather)).
here="$(cd "$(dirname "$0")" && pwd)"
python="${PYTHON:-$here/../../../.venv/bin/python}"
cd /tmp || exit 1
for _ in $(seq "$3"); do
  for tree in "$4" "$5"; do
    echo -n "$tree: "
    PYTHONSAFEPATH=1 PYTHONPATH="$tree" timeout 900 "$python" "$here/rebuild_in_step.py" "$1" "$2" 2>&1 | grep -v Warn | tail -1
  done
done
