#!/bin/bash
# jdem bench speed --ensemble K on two trees, one process after the other, alternating (T15):
#   bash docs/bench/stop23/ens_trees.sh K MODE PAIRS BEFORE_TREE AFTER_TREE
# e.g. after `git worktree add /tmp/wt-h a61bd40`: ens_trees.sh 8 packings 2 /tmp/wt-h "$PWD"
here="$(cd "$(dirname "$0")" && pwd)"
python="${PYTHON:-$here/../../../.venv/bin/python}"
cd /tmp || exit 1
for _ in $(seq "$3"); do
  for tree in "$4" "$5"; do
    echo "== $tree K=$1 $2 load $(cut -d' ' -f1-3 /proc/loadavg)"
    PYTHONSAFEPATH=1 PYTHONPATH="$tree" timeout 900 "$python" -m jdem.cli bench speed --scenes seed \
      --sizes 570 --precisions float32 --ensemble "$1" --ensemble-mode "$2" --repeat 3 \
      --out "/tmp/ens_$(basename "$tree")_$1_$2.json" 2>&1 | grep -E "^seed"
  done
done
