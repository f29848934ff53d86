#!/usr/bin/env bash
# The reported runs (README, results). Reaching: every algorithm with its tuned settings
# (`ddpp_bench.tune --best` of its PlanarReach6-v1 planner_demos study, docs/tuning.md) under each
# protocol. The cloth, which has no study of its own, under two rules (docs/tuning.md): every
# algorithm at its config defaults (cloth), and with its reaching settings (cloth_transfer). One
# runs folder per protocol or rule: results/final/<folder>/<task>/<algo>/seed_<k>/. Resumable:
# rerunning skips finished runs and resumes partial ones. The leaderboard of each folder:
#   .venv/bin/python -m ddpp_bench.leaderboard --runs results/final/planner_demos  (paper, cloth_transfer)
# STAGES picks the stages (default: all, in this order: the issues' runs first, then the second
# cloth rule), ALGOS the algorithms of every stage
# (default: each stage's own, below), WORKERS the parallel runs; SEEDS_* the seeds (the issue's 10
# per reaching task and 5 on the cloth; PlanarReach15's 5 until the budget allows 10, docs/tuning.md).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
WORKERS=${WORKERS:-2}
STAGES=${STAGES:-"reach6_demos reach6_paper cloth reach15_demos reach15_paper cloth_transfer"}
SEEDS_REACH=${SEEDS_REACH:-0-9}
SEEDS_REACH15=${SEEDS_REACH15:-0-4}
SEEDS_CLOTH=${SEEDS_CLOTH:-0-4}
# Each stage: task, protocol (the cloth has one: the paper's), seeds, settings (tuned | defaults),
# runs folder under results/final/.
declare -A STAGE=([reach6_demos]="PlanarReach6-v1 planner_demos $SEEDS_REACH tuned planner_demos"
                  [reach6_paper]="PlanarReach6-v1 paper $SEEDS_REACH tuned paper"
                  [cloth_transfer]="FlipCloth-v0 paper $SEEDS_CLOTH tuned cloth_transfer"
                  [cloth]="FlipCloth-v0 paper $SEEDS_CLOTH defaults paper"
                  [reach15_demos]="PlanarReach15-v1 planner_demos $SEEDS_REACH15 tuned planner_demos"
                  [reach15_paper]="PlanarReach15-v1 paper $SEEDS_REACH15 tuned paper")
# Every stage runs the paper's four, M-DQN and DrQ(eps); Duel DDPP + augmentation answers its
# question on one stage (docs/tuning.md).
AGENTS="duel_ddpp ddpp dqn duel_dqn mdqn drq"
declare -A STAGE_ALGOS=([reach6_demos]="$AGENTS duel_ddpp_aug")
for stage in $STAGES; do
  [[ -n "${STAGE[$stage]:-}" ]] || { echo "unknown stage $stage (valid: ${!STAGE[*]})" >&2; exit 2; }
done
stage_algos() { echo "${ALGOS:-${STAGE_ALGOS[$1]:-$AGENTS}}"; }
# Fails (naming the study) if a study is missing or unfinished, before anything trains.
declare -A BEST
for algo in $(for stage in $STAGES; do stage_algos "$stage"; done | tr ' ' '\n' | sort -u); do
  BEST[$algo]=$($PY -m ddpp_bench.tune --task PlanarReach6-v1 --protocol planner_demos --out-root results/tuning --algo "$algo" --best)
done
# Tuned settings differ per algorithm (and DDPP and Duel DDPP share a flag group), so each gets its
# own sweep; at the defaults one sweep takes them all, which keeps every worker busy to the end.
sweep() { stage=$1 task=$2 protocol=$3 seeds=$4 settings=$5 folder=$6
          algos=$(stage_algos "$stage")
          if [[ $settings == tuned ]]; then grids=(); for algo in $algos; do grids+=("${BEST[$algo]}"); done
          else grids=("--algos $algos"); fi
          for args in "${grids[@]}"; do
            $PY -m ddpp_bench.sweep --tasks "$task" --seeds "$seeds" --workers "$WORKERS" --protocol "$protocol" \
              --out-root "results/final/$folder" $args
          done; }
for stage in $STAGES; do sweep "$stage" ${STAGE[$stage]}; done
