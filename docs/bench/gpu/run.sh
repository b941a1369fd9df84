#!/usr/bin/env bash
# Issue 9 item 6 on a GPU: the speed, ensemble and gradient benchmarks, unchanged, in one call
# of about 8 minutes (docs/bench/gpu/README.md). From the repository root on the device:
#
#     bash docs/bench/gpu/run.sh          # run(command=..., carry=[".whl"], timeout_s=600)
#
# Results (JSON, and log.txt with every command's own output) go to $OUT (default: gpu_out/).
# Each benchmark has its own time limit, so one that hangs cannot take the others' time.
# PY picks the interpreter (default python3: the device image's, with JAX and its CUDA plugin).
set -uo pipefail
PY=${PY:-python3}
OUT=${OUT:-gpu_out}
mkdir -p "$OUT"
LOG="$OUT/log.txt"
if [ -d .whl ]; then
  $PY -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/jdem_site .whl/*.whl || exit 1
  export PYTHONPATH=/tmp/jdem_site:$PWD
else
  export PYTHONPATH=$PWD
fi
export PYTHONUNBUFFERED=1
step() {  # step LIMIT_S NAME ARGS...: one benchmark, its output into the log
  local limit=$1 name=$2; shift 2
  echo "=== $name: jdem $* ($(date -u +%H:%M:%S))" | tee -a "$LOG"
  timeout "$limit" $PY -m jdem.cli "$@" 2>&1 | grep -v "FutureWarning\|warnings.warn" | tee -a "$LOG"
  echo "=== $name: exit ${PIPESTATUS[0]} ($(date -u +%H:%M:%S))" | tee -a "$LOG"
}
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 || true
  $PY -c "import jax, jaxlib; print('jax', jax.__version__, 'jaxlib', jaxlib.__version__, jax.devices())"
  nproc; uptime; } 2>&1 | tee -a "$LOG"
S="--scenes seed --precisions float32"
# 1. throughput and the rebuild cost (item 2) at N = 570 and 5,000
step 150 speed bench speed $S --sizes 570,5000 --profile --profile-steps 10 \
  --timeout 140 --out "$OUT/speed.json"
# 2. ensembles (item 3): K = 8 as on the CPU, and K = 64, where a GPU should amortise
step 130 ens8 bench speed $S --sizes 570 --ensemble 8 --repeat 3 --timeout 60 \
  --out "$OUT/ens8.json"
step 130 ens64 bench speed $S --sizes 570 --ensemble 64 --repeat 3 --timeout 60 \
  --out "$OUT/ens64.json"
# 3. reverse-mode memory and time (item 5), frames ~ sqrt(steps), float64
step 110 gradient bench gradient --duration 0.05 --frames 69 --modes forward,grad \
  --repeat 1 --timeout 100 --out "$OUT/gradient.json"
# 4. the same machine's CPU, side by side with step 1 at N = 570
JAX_PLATFORMS=cpu step 70 cpu bench speed $S --sizes 570 --timeout 60 \
  --out "$OUT/speed_cpu.json"
ls -l "$OUT" | tee -a "$LOG"
