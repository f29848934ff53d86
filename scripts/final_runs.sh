#!/usr/bin/env bash
# The reported runs (README, results): every algorithm with its tuned settings
# (`ddpp_bench.tune --best` of its PlanarReach6-v1 planner_demos study, runs/TUNING.md) under each
# protocol, one runs folder per protocol: runs/final/<protocol>/<task>/<algo>/seed_<k>/. Resumable:
# rerunning skips finished runs and resumes partial ones. The leaderboard of each folder:
#   .venv/bin/python -m ddpp_bench.leaderboard --runs runs/final/planner_demos  (and runs/final/paper)
# STAGES picks the stages (default: all, in this order), ALGOS the algorithms, WORKERS the
# parallel runs; SEEDS_REACH / SEEDS_CLOTH the seeds (the issue's 10 and 5).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
WORKERS=${WORKERS:-2}
ALGOS=${ALGOS:-"duel_ddpp ddpp dqn duel_dqn mdqn drq duel_ddpp_aug"}
STAGES=${STAGES:-"reach6_demos reach6_paper cloth reach15_demos reach15_paper"}
SEEDS_REACH=${SEEDS_REACH:-0-9}
SEEDS_CLOTH=${SEEDS_CLOTH:-0-4}
# Each stage: task, protocol, seeds (the cloth has one protocol: the paper's).
declare -A STAGE=([reach6_demos]="PlanarReach6-v1 planner_demos $SEEDS_REACH"
                  [reach6_paper]="PlanarReach6-v1 paper $SEEDS_REACH"
                  [cloth]="FlipCloth-v0 paper $SEEDS_CLOTH"
                  [reach15_demos]="PlanarReach15-v1 planner_demos $SEEDS_REACH"
                  [reach15_paper]="PlanarReach15-v1 paper $SEEDS_REACH")
for stage in $STAGES; do
  [[ -n "${STAGE[$stage]:-}" ]] || { echo "unknown stage $stage (valid: ${!STAGE[*]})" >&2; exit 2; }
done
# Fails (naming the study) if a study is missing or unfinished, before anything trains.
declare -A BEST
for algo in $ALGOS; do
  BEST[$algo]=$($PY -m ddpp_bench.tune --task PlanarReach6-v1 --protocol planner_demos --algo "$algo" --best)
done
sweep() { task=$1 protocol=$2 seeds=$3
          for algo in $ALGOS; do
            $PY -m ddpp_bench.sweep --tasks "$task" --seeds "$seeds" --workers "$WORKERS" --protocol "$protocol" \
              --out-root "runs/final/$protocol" ${BEST[$algo]}
          done; }
for stage in $STAGES; do sweep ${STAGE[$stage]}; done
