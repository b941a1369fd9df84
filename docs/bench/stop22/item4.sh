export PYTHONSAFEPATH=1 LD_LIBRARY_PATH=/tmp/lmp/mpich/lib
LMP="PYTHONPATH=/tmp/lmp/site"
run() { # tree label args...
  tree=$1; label=$2; shift 2
  echo "== $label $tree load $(cut -d' ' -f1-3 /proc/loadavg)"
  PYTHONPATH=$tree:/tmp/lmp/site PATH=/tmp/lmp/site/bin:$PATH timeout 900 /work/main/.venv/bin/python -m jdem.cli bench speed "$@" --out bench_$label.json 2>&1 | grep -v -i warn | tail -12
}
run /work/main dam_after --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1 --lammps --lammps-np 1 --timeout 600
run /tmp/wt-b dam_before --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1
run /work/main box_after --scenes gravel --sizes 5000 --lammps-sizes 5000 --precisions float32 --no-pillars --lammps --lammps-np 1 --timeout 600
run /tmp/wt-b box_before --scenes gravel --sizes 5000 --precisions float32 --no-pillars
run /work/main dam_after2 --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1
