# Seed scene at N = 5,000 (cell lists): rebuild and step cost, cell search (AFTER) against
# jax-md cell-list update + pair derivation (BEFORE: a checkout of 9ed6d3a), alternating.
# AFTER=/path/to/jdem BEFORE=/path/to/jdem-9ed6d3a bash run.sh
# PYTHONSAFEPATH=1 (inherited by the bench workers): python -m would otherwise put the current directory (a checkout) first on sys.path and
# import it instead of $T.
set -x
J=${PY:-.venv/bin/python}
for tag in after before after2 before2; do
  case $tag in after*) T=$AFTER;; before*) T=$BEFORE;; esac
  PYTHONSAFEPATH=1 PYTHONPATH=$T timeout 900 $J -m jdem.cli bench speed --scenes seed --sizes 5000 --precisions float32 --profile --profile-steps 10 --timeout 600 --out prof5k_$tag.json > prof5k_$tag.out 2>&1
  uptime >> loads.txt
done
