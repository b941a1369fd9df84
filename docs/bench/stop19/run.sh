#!/bin/bash
# Final stop-19 measurements, one job at a time, from the current (neutral) folder: seed pairs
# on b815270 (/tmp/wt-fin) against de6dfb1, --profile, LAMMPS dam and plain box.
here=$(dirname "$0")
bash "$here/seed_pairs.sh" /tmp/wt-de6 /tmp/wt-fin /tmp/wt-fin /tmp/wt-de6
export PYTHONSAFEPATH=1 PYTHONPATH=/tmp/wt-fin:/tmp/lmp/site PATH=/tmp/lmp/site/bin:$PATH LD_LIBRARY_PATH=/tmp/lmp/mpich/lib
PY=${PY:-/work/main/.venv/bin/python}
echo "== profile load: $(cut -d' ' -f1-3 /proc/loadavg)"
"$PY" -m jdem.cli bench speed --scenes seed --sizes 570,5000 --precisions float32 --profile --profile-steps 10 --out prof_fin.json 2>&1 | grep -v Warn | tail -12
echo "== lammps load: $(cut -d' ' -f1-3 /proc/loadavg)"
"$PY" -m jdem.cli bench speed --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1 --lammps --lammps-np 1 --timeout 600 --out lam2000_fin.json 2>&1 | grep -v Warn | grep -E "ratio|LAMMPS np1|jdem  |N ="
echo "== box load: $(cut -d' ' -f1-3 /proc/loadavg)"
"$PY" -m jdem.cli bench speed --scenes gravel --sizes 5000 --lammps-sizes 5000 --precisions float32 --no-pillars --lammps --lammps-np 1 --timeout 600 --out lambox_fin.json 2>&1 | grep -v Warn | grep -E "ratio|LAMMPS np1|jdem  |N ="
echo "== done load: $(cut -d' ' -f1-3 /proc/loadavg)"
