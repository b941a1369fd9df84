#!/bin/bash
# What was run for the "Speed for calibration: before and after" section of docs/PERFORMANCE.md,
# in this order, one job at a time (paths as on the measuring machine; /work/wt-baseline = de6dfb1).
# Seed full run, before (wt-baseline) then after (wt-perf), alternated, load recorded
J=/work/main/.venv/bin/python
cd /work/perfruns
for tag in before after; do
  if [ $tag = before ]; then T=/work/wt-baseline; else T=/work/wt-perf; fi
  echo "== $tag $(date -u +%T) $(uptime)" >> seed_ab.log
  ( cd $T && PYTHONPATH=$T /usr/bin/time -v $J -m jdem.cli run sabo_dam_seed -o /work/perfruns/seed_$tag.h5 ) > seed_$tag.out 2> seed_$tag.err
  echo "rc=$? end $(date -u +%T) $(uptime)" >> seed_ab.log
  tail -3 seed_$tag.out >> seed_ab.log
done
#!/bin/bash
# Benchmarks of issue 9, one at a time (the machine also runs two calibration studies).
J=/work/main/.venv/bin/python
export PATH=/work/perfruns/lmp_site/bin:$PATH
export LD_LIBRARY_PATH=/work/perfruns/mpi_prefix/lib
cd /work/perfruns
run() {  # tag tree logname args...
  local tree=$1 name=$2; shift 2
  echo "== $name start $(date -u +%T) $(uptime)" >> queue.log
  ( cd /work/perfruns && PYTHONPATH=$tree:/work/perfruns/lmp_site /usr/bin/time -v $J -m jdem.cli "$@" ) > $name.out 2> $name.err
  echo "== $name rc=$? end $(date -u +%T) $(uptime)" >> queue.log
}
A=/work/wt-perf; B=/work/wt-baseline
# 4. LAMMPS side by side (np 1), dam scene 2000 flowing steps; plain box
run $A lam2000_after bench speed --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1 --lammps --lammps-np 1 --timeout 600 --out lam2000_after.json
run $B lam2000_before bench speed --scenes gravel --sizes 570,5000 --precisions float32 --steps 2000 --repeat 1 --lammps --lammps-np 1 --timeout 600 --out lam2000_before.json
run $A lambox_after bench speed --scenes gravel --sizes 5000 --lammps-sizes 5000 --precisions float32 --no-pillars --lammps --lammps-np 1 --timeout 600 --out lambox_after.json
run $B lambox_before bench speed --scenes gravel --sizes 5000 --lammps-sizes 5000 --precisions float32 --no-pillars --lammps --lammps-np 1 --timeout 600 --out lambox_before.json
# 3. ensembles
for K in 2 4 8; do
  run $A ens${K}_after bench speed --scenes seed --sizes 570 --precisions float32 --ensemble $K --repeat 3 --timeout 900 --out ens${K}_after.json
done
# 2. profile (rebuild cost) seed 570 and 5000, after and before
run $A prof_after bench speed --scenes seed --sizes 570,5000 --precisions float32 --profile --profile-steps 10 --timeout 600 --out prof_after.json
run $B prof_before bench speed --scenes seed --sizes 570,5000 --precisions float32 --profile --profile-steps 10 --timeout 600 --out prof_before.json
run2() {
  local tree=$1 name=$2; shift 2
  echo "== $name start $(date -u +%T) $(uptime)" >> queue.log
  ( cd /work/perfruns && PYTHONPATH=$tree /usr/bin/time -v $J "$@" ) > $name.out 2> $name.err
  echo "== $name rc=$? end $(date -u +%T) $(uptime)" >> queue.log
}
# 2. rebuilds over the full seed run (after, then before)
run2 $A count_after count_rebuilds.py count_after.json
run2 $B count_before count_rebuilds.py count_before.json
# 5. gradient memory against horizon: frames = sqrt(steps) (stride ~ sqrt(T)), float64 (bench default)
run2 $A grad_f10_005_after -m jdem.cli bench gradient --duration 0.05 --frames 10 --modes forward,grad --repeat 1 --out grad_f10_005_after.json
run2 $B grad_f10_005_before -m jdem.cli bench gradient --duration 0.05 --frames 10 --modes forward,grad --repeat 1 --out grad_f10_005_before.json
run2 $A grad_f10_010_after -m jdem.cli bench gradient --duration 0.1 --frames 10 --modes forward,grad --repeat 1 --out grad_f10_010_after.json
for hf in 0.05:69 0.1:97 0.2:137 0.4:194 1.2:336; do
  h=${hf%:*}; f=${hf#*:}
  run2 $A grad_sq_${h}_after -m jdem.cli bench gradient --duration $h --frames $f --modes forward,grad --repeat 1 --timeout 900 --out grad_sq_${h}_after.json
done
# (the second seed pair is at the end: queue6)
echo "== queue_all done $(date -u +%T) $(uptime)" >> queue.log

# --- queue3.sh (after the above)
J=/work/main/.venv/bin/python
cd /work/perfruns
while kill -0 $(cat queue_all.pid) 2>/dev/null; do sleep 5; done
for tag in before after; do
  if [ $tag = before ]; then T=/work/wt-baseline; else T=/work/wt-perf; fi
  echo "== ensab_$tag start $(date -u +%T) $(uptime)" >> queue.log
  PYTHONPATH=$T /usr/bin/time -v $J ens_ab.py ensab_$tag.json 2,4,8 500 > ensab_$tag.out 2> ensab_$tag.err
  echo "== ensab_$tag rc=$? end $(date -u +%T) $(uptime)" >> queue.log
done

# --- queue4.sh (after the above)
J=/work/main/.venv/bin/python
cd /work/perfruns
while kill -0 $(cat queue3.pid) 2>/dev/null; do sleep 5; done
for tag in after before; do
  if [ $tag = before ]; then T=/work/wt-baseline; else T=/work/wt-perf; fi
  echo "== prof5k2_$tag start $(date -u +%T) $(uptime)" >> queue.log
  PYTHONPATH=$T /usr/bin/time -v $J -m jdem.cli bench speed --scenes seed --sizes 5000 --precisions float32 --profile --profile-steps 10 --timeout 600 --out prof5k2_$tag.json > prof5k2_$tag.out 2> prof5k2_$tag.err
  echo "== prof5k2_$tag rc=$? end $(date -u +%T) $(uptime)" >> queue.log
done

# --- queue5.sh (after the above)
J=/work/main/.venv/bin/python
cd /work/perfruns
while kill -0 $(cat queue4.pid) 2>/dev/null; do sleep 5; done
for tag in after before; do
  if [ $tag = before ]; then T=/work/wt-baseline; else T=/work/wt-perf; fi
  echo "== profgr_$tag start $(date -u +%T) $(uptime)" >> queue.log
  PYTHONPATH=$T /usr/bin/time -v $J -m jdem.cli bench speed --scenes gravel --sizes 5000 --precisions float32 --profile --profile-steps 10 --timeout 600 --out profgr_$tag.json > profgr_$tag.out 2> profgr_$tag.err
  echo "== profgr_$tag rc=$? end $(date -u +%T) $(uptime)" >> queue.log
done

# --- queue6.sh (1. second seed pair, the other order: after first)
J=/work/main/.venv/bin/python
cd /work/perfruns
while kill -0 $(cat queue5.pid) 2>/dev/null; do sleep 5; done
for tag in after2 before2; do
  if [ $tag = before2 ]; then T=/work/wt-baseline; else T=/work/wt-perf; fi
  echo "== seed_$tag start $(date -u +%T) $(uptime)" >> queue.log
  ( cd /work/perfruns && PYTHONPATH=$T /usr/bin/time -v $J -m jdem.cli run sabo_dam_seed -o /work/perfruns/seed_$tag.h5 ) > seed_$tag.out 2> seed_$tag.err
  echo "== seed_$tag rc=$? end $(date -u +%T) $(uptime)" >> queue.log
done

# --- queue7.sh (1. third seed pair, before first)
J=/work/main/.venv/bin/python
cd /work/perfruns
for tag in before3 after3; do
  if [ $tag = before3 ]; then T=/work/wt-baseline; else T=/work/wt-perf; fi
  echo "== seed_$tag start $(date -u +%T) $(uptime)" >> queue.log
  ( cd /work/perfruns && PYTHONPATH=$T /usr/bin/time -v $J -m jdem.cli run sabo_dam_seed -o /work/perfruns/seed_$tag.h5 ) > seed_$tag.out 2> seed_$tag.err
  echo "== seed_$tag rc=$? end $(date -u +%T) $(uptime)" >> queue.log
done
