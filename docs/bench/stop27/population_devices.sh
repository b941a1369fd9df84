#!/usr/bin/env bash
# A full-length CMA-ES generation of the seed (7 thetas x 2 packings, 1.2 s) on a list of CPU
# device counts, one process each, alternating: docs/PERFORMANCE.md T19.
# Usage: [POP_ARGS="B K DURATION REPEAT"] bash docs/bench/stop27/population_devices.sh [DEVICES...]
# (default 8 4 1 8 devices; POP_ARGS default "7 2 1.2 1": population.py's arguments; T19 also ran
# POP_ARGS="7 1 1.2 1" with 8 2 8 2 and POP_ARGS="1 1 1.2 2" with 1 8 2 1 8 2)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../../.." && pwd)
py=${PY:-$root/.venv/bin/python}
for n in ${@:-8 4 1 8}; do
  echo "$(date +%H:%M:%S) load $(cut -d' ' -f1 /proc/loadavg): JDEM_CPU_DEVICES=$n"
  (cd /tmp && JDEM_CPU_DEVICES=$n PYTHONSAFEPATH=1 PYTHONPATH=$root "$py" \
    "$root/docs/bench/stop25/population.py" ${POP_ARGS:-7 2 1.2 1})
done
echo "$(date +%H:%M:%S) load $(cut -d' ' -f1 /proc/loadavg): done"
