#!/usr/bin/env bash
# The Optuna studies of docs/tuning.md, two streams at a time (one per core). Rerunning continues
# unfinished studies where they stopped (python -m ddpp_bench.tune resumes its trials).
#   bash scripts/tune_studies.sh reach   # every algorithm, 12 trials, PlanarReach6-v1, planner_demos
#   bash scripts/tune_studies.sh cloth   # every algorithm, 6 trials, FlipCloth-v0 (not the reported route)
# STREAMS="1" (or "2") runs one stream only, to share the cores with other work.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
case "${1:-}" in
  reach) ARGS="--task PlanarReach6-v1 --protocol planner_demos --trials 12" ;;
  cloth) ARGS="--task FlipCloth-v0 --trials 6" ;;
  *) echo "usage: $0 reach|cloth" >&2; exit 2 ;;
esac
study() { for algo in "$@"; do $PY -m ddpp_bench.tune $ARGS --out-root results/tuning --algo "$algo"; done; }
# Two streams of about equal work: the DDPP family's runs are the longest (larger DPP budgets).
declare -A STREAM=([1]="duel_ddpp ddpp dqn" [2]="duel_dqn mdqn drq duel_ddpp_aug")
STREAMS=${STREAMS:-1 2}
for s in $STREAMS; do
  [[ -n "${STREAM[$s]:-}" ]] || { echo "unknown stream $s (valid: 1 2)" >&2; exit 2; }
done
[[ $(tr ' ' '\n' <<< "$STREAMS" | sort | uniq -d) == "" ]] || { echo "STREAMS names a stream twice: $STREAMS" >&2; exit 2; }
pids=()
for s in $STREAMS; do study ${STREAM[$s]} & pids+=($!); done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=$?; done
exit "$status"
