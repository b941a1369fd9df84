# XLA flags against the default, alternating processes (T15): bash flags.sh gravel 570 2000 5 [box]
B="--xla_cpu_experimental_ynn_fusion_type="
for round in 1 2; do
for F in "" "--xla_cpu_copy_insertion_use_region_analysis=true" "--xla_cpu_enable_concurrency_optimized_scheduler=false" "--xla_cpu_use_multi_output_fusion=false"; do
  XLA_FLAGS="$B $F" PYTHONSAFEPATH=1 PYTHONPATH=/work/main /work/main/.venv/bin/python "$(dirname "$0")/rate.py" "$@" 2>&1 | grep -v -i warn | tail -1
done; done
