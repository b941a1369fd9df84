#!/bin/bash
# final stop-19 measurements, from a neutral folder, one job at a time
cd /tmp/t2
i=0
for tree in wt-de6 wt-fin wt-fin wt-de6; do
  i=$((i+1))
  echo "== seed $i $tree load: $(cut -d' ' -f1-3 /proc/loadavg)"
  JDEM_COMPILATION_CACHE=off PYTHONSAFEPATH=1 PYTHONPATH=/tmp/$tree /usr/bin/time -f "wall %e s user %U s sys %S s maxrss %M kB" \
    /work/main/.venv/bin/python -c "import jdem,sys; print('jdem from', jdem.__file__); from jdem.cli import main; sys.exit(main(['run','sabo_dam_seed','-o','seed_${tree}_$i.h5']))" 2>&1 | tr '\r' '\n' | grep -E "jdem from|jdem: wrote|wall "
  echo "   end load: $(cut -d' ' -f1-3 /proc/loadavg)"
done
export PYTHONSAFEPATH=1 PYTHONPATH=/tmp/wt-fin:/tmp/lmp/site PATH=/tmp/lmp/site/bin:$PATH LD_LIBRARY_PATH=/tmp/lmp/mpich/lib
echo "== profile load: $(cut -d' ' -f1-3 /proc/loadavg)"
/work/main/.venv/bin/python -m jdem.cli bench speed --scenes seed --sizes 570,5000 --precisions float32 --profile --profile-steps 10 --out prof_fin.json 2>&1 | grep -v Warn | tail -12
echo "== lammps load: $(cut -d' ' -f1-3 /proc/loadavg)"
/work/main/.venv/bin/python -m jdem.cli bench speed --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1 --lammps --lammps-np 1 --timeout 600 --out lam2000_fin.json 2>&1 | grep -v Warn | grep -E "ratio|LAMMPS np1|jdem  |N ="
echo "== box load: $(cut -d' ' -f1-3 /proc/loadavg)"
/work/main/.venv/bin/python -m jdem.cli bench speed --scenes gravel --sizes 5000 --lammps-sizes 5000 --precisions float32 --no-pillars --lammps --lammps-np 1 --timeout 600 --out lambox_fin.json 2>&1 | grep -v Warn | grep -E "ratio|LAMMPS np1|jdem  |N ="
echo "== done load: $(cut -d' ' -f1-3 /proc/loadavg)"
