#!/usr/bin/env bash
# The tuning grid behind docs/tuning.md: every algorithm gets the same budget (two settings,
# seed 100, PlanarReach6-v0, 14 iterations); the reported seeds 0-4 never enter tuning.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
OUT=${OUT:-results/tuning}
sweep() { name=$1; shift; $PY -m ddpp_bench.sweep --tasks PlanarReach6-v0 --seeds 100 --workers 1 --out-root "$OUT/$name" "$@"; }
# Two streams on the two cores. Setting a: the defaults (DDPP with N = 1 and a 50-step cap,
# to fit the budget); setting b: a shorter horizon and a larger step for everyone
# (gamma 0.8, lr 1e-3), the two knobs the first results pointed at.
B_DDPP="--ddpp.gamma 0.8 --ddpp.lr 1e-3"
B_DQN="--dqn.gamma 0.8 --dqn.lr 1e-3 --mdqn.gamma 0.8 --mdqn.lr 1e-3"
(
  sweep ddpp_a --algos ddpp duel_ddpp --ddpp.num-subproblems 1 --ddpp.max-steps 50
  sweep ddpp_b --algos ddpp duel_ddpp --ddpp.num-subproblems 1 --ddpp.max-steps 50 $B_DDPP
) &
(
  sweep dqn_a --algos dqn duel_dqn mdqn
  sweep dqn_b --algos dqn duel_dqn mdqn $B_DQN
) &
wait
for d in "$OUT"/*/; do $PY -m ddpp_bench.leaderboard --runs "$d" --no-plots; done
