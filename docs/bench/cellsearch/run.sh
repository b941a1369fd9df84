# Seed scene at N = 5,000 (cell lists): rebuild and step cost, cell search (AFTER) against
# jax-md cell-list update + pair derivation (BEFORE: a checkout of 9ed6d3a), alternating.
# AFTER=/path/to/jdem BEFORE=/path/to/jdem-9ed6d3a bash run.sh
set -x
J=${PY:-.venv/bin/python}
for tag in after before after2 before2; do
  case $tag in after*) T=$AFTER;; before*) T=$BEFORE;; esac
  PYTHONPATH=$T timeout 900 $J -m jdem.cli bench speed --scenes seed --sizes 5000 --precisions float32 --profile --profile-steps 10 --timeout 600 --out prof5k_$tag.json > prof5k_$tag.out 2>&1
  uptime >> loads.txt
done
