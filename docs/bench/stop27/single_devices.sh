#!/usr/bin/env bash
# One seed member over the full 1.2 s, alone, in processes with 1, 2 and 8 CPU devices,
# alternating: Problem.measure_unit, then Problem.evaluate of that one member twice
# (docs/PERFORMANCE.md T19). Usage: bash docs/bench/stop27/single_devices.sh [DEVICES...]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../../.." && pwd)
py=${PY:-$root/.venv/bin/python}
for n in "${@:-1 8 2 1 8 2}"; do
  for d in $n; do
    echo "$(date +%H:%M:%S) load $(cut -d' ' -f1 /proc/loadavg): JDEM_CPU_DEVICES=$d"
    (cd /tmp && JDEM_CPU_DEVICES=$d PYTHONSAFEPATH=1 PYTHONPATH=$root "$py" \
      "$root/docs/bench/stop25/population.py" 1 1 1.2 2)
  done
done
echo "$(date +%H:%M:%S) load $(cut -d' ' -f1 /proc/loadavg): done"
