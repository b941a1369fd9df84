#!/bin/bash
# Issue 9 item 4 in stop 24 (T16): `jdem bench speed --lammps` on this tree (LAMMPS -np 1 beside
# it) and on the tree before (BEFORE, e.g. `git worktree add /tmp/wt-23 ec1af39`), box then dam.
#   bash docs/bench/stop24/item4.sh BEFORE_TREE   (LAMMPS as in docs/bench/stop22/item4.sh)
here="$(cd "$(dirname "$0")/../../.." && pwd)"
before="$1"
export PYTHONSAFEPATH=1 LD_LIBRARY_PATH=/tmp/lmp/mpich/lib
cd /tmp || exit 1
run() { # tree label args...
  tree=$1; label=$2; shift 2
  echo "== $label $tree load $(cut -d' ' -f1-3 /proc/loadavg)"
  PYTHONPATH=$tree:/tmp/lmp/site PATH=/tmp/lmp/site/bin:$PATH timeout 900 "$here/.venv/bin/python" -m jdem.cli bench speed "$@" --out "bench_$label.json" 2>&1 | grep -v -i warn | tail -12
}
run "$here" box_after --scenes gravel --sizes 5000 --lammps-sizes 5000 --precisions float32 --no-pillars --lammps --lammps-np 1 --timeout 600
run "$before" box_before --scenes gravel --sizes 5000 --precisions float32 --no-pillars
run "$here" dam_after --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1 --lammps --lammps-np 1 --timeout 600
run "$before" dam_before --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1
