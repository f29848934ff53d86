#!/usr/bin/env bash
# The tuning grid behind runs/TUNING.md: every algorithm gets the same budget (two settings,
# seed 100, PlanarReach6-v0, 14 iterations); the reported seeds 0-4 never enter tuning.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
OUT=${OUT:-runs/tuning}
sweep() { name=$1; shift; $PY -m ddpp_bench.sweep --tasks PlanarReach6-v0 --seeds 100 --workers 1 --out-root "$OUT/$name" "$@"; }
# Two streams on the two cores.
(
  sweep ddpp_a --algos ddpp duel_ddpp --ddpp.num-subproblems 1 --ddpp.max-steps 50 --ddpp.eta 1.0
  sweep ddpp_b --algos ddpp duel_ddpp --ddpp.num-subproblems 1 --ddpp.max-steps 50 --ddpp.eta 3.0
) &
(
  sweep dqn_a --algos dqn duel_dqn mdqn
  sweep dqn_b --algos dqn duel_dqn mdqn --dqn.lr 1e-3 --dqn.target-update-interval 50 \
    --mdqn.lr 1e-3 --mdqn.target-update-interval 50
) &
wait
for d in "$OUT"/*/; do $PY -m ddpp_bench.leaderboard --runs "$d" --no-plots; done
