#!/bin/bash
# Seed runs (cache off) on the given trees, in the given order, one job at a time, from the
# current folder (run it from outside every checkout: PYTHONSAFEPATH=1 then makes PYTHONPATH
# pick the tree; the log prints jdem.__file__). Trees: `git worktree add /tmp/wt-de6 de6dfb1` etc.
#   bash seed_pairs.sh /tmp/wt-de6 /tmp/wt-new /tmp/wt-head /tmp/wt-new /tmp/wt-de6 /tmp/wt-head
PY=${PY:-/work/main/.venv/bin/python}
i=0
for tree in "$@"; do
  i=$((i+1))
  name=$(basename "$tree")
  echo "== seed $i $name load: $(cut -d' ' -f1-3 /proc/loadavg)"
  JDEM_COMPILATION_CACHE=off PYTHONSAFEPATH=1 PYTHONPATH=$tree /usr/bin/time -f "wall %e s user %U s sys %S s maxrss %M kB" \
    "$PY" -c "import jdem,sys; print('jdem from', jdem.__file__); from jdem.cli import main; sys.exit(main(['run','sabo_dam_seed','-o','seed_${name}_$i.h5']))" 2>&1 | tr '\r' '\n' | grep -E "jdem from|jdem: wrote|wall "
  echo "   end load: $(cut -d' ' -f1-3 /proc/loadavg)"
done
