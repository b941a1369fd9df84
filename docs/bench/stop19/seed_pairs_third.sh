#!/bin/bash
# final stop-19 measurements, from a neutral folder, one job at a time
cd /tmp/t3
i=0
for tree in wt-de6 main main wt-de6; do
  i=$((i+1))
  echo "== seed $i $tree load: $(cut -d' ' -f1-3 /proc/loadavg)"
  JDEM_COMPILATION_CACHE=off PYTHONSAFEPATH=1 PYTHONPATH=$( [ $tree = main ] && echo /work/main || echo /tmp/$tree ) /usr/bin/time -f "wall %e s user %U s sys %S s maxrss %M kB" \
    /work/main/.venv/bin/python -c "import jdem,sys; print('jdem from', jdem.__file__); from jdem.cli import main; sys.exit(main(['run','sabo_dam_seed','-o','seed_${tree}_$i.h5']))" 2>&1 | tr '\r' '\n' | grep -E "jdem from|jdem: wrote|wall "
  echo "   end load: $(cut -d' ' -f1-3 /proc/loadavg)"
done
