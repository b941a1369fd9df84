#!/bin/bash
# T1 pairs: before (de6dfb1), stop-18 main (747375d), this commit, alternating, from a neutral dir
cd /tmp/t1
i=0
for tree in wt-de6 wt-new wt-head wt-new wt-de6 wt-head; do
  i=$((i+1))
  echo "== $i $tree load: $(cut -d' ' -f1-3 /proc/loadavg)"
  JDEM_COMPILATION_CACHE=off PYTHONSAFEPATH=1 PYTHONPATH=/tmp/$tree /usr/bin/time -f "wall %e s user %U s sys %S s maxrss %M kB" \
    /work/main/.venv/bin/python -c "import jdem,sys; print('jdem from', jdem.__file__); from jdem.cli import main; sys.exit(main(['run','sabo_dam_seed','-o','seed_${tree}_$i.h5']))" 2>&1 | tr '\r' '\n' | grep -E "jdem from|jdem: wrote|wall "
  echo "   end load: $(cut -d' ' -f1-3 /proc/loadavg)"
done
