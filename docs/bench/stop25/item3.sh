#!/bin/bash
# Item 3: `jdem bench speed --ensemble K` for the seed at N = 570 (spread over 8 CPU devices,
# one vmapped batch on one device, member 0 alone in one-device processes before and after).
# Usage: bash docs/bench/stop25/item3.sh [LOG]   (run from any folder; jdem on PYTHONPATH or installed)
set -u
log=${1:-item3.txt}
for args in "8 packings" "8 params" "16 packings" "4 packings" "2 packings"; do
  set -- $args
  echo "## K=$1 $2 $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)" >> "$log"
  jdem bench speed --scenes seed --sizes 570 --precisions float32 --ensemble "$1" \
    --ensemble-mode "$2" --repeat 5 --out "/tmp/bench_ens_$1_$2.json" 2>&1 | grep -v -i warn >> "$log"
done
