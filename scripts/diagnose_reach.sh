#!/usr/bin/env bash
# The reaching diagnosis behind results/DIAGNOSIS.md: every experiment on PlanarReach6-v1, tuning
# seeds only (100-104; reported seeds are 0-9), the paper's 14 iterations (2,100 own samples)
# unless the experiment is about more samples. SEEDS=103-104 adds seeds to the same folders;
# ONLY, WORKERS, PY, OUT and how a rerun resumes: scripts/diagnosis_sweeps.sh.
set -euo pipefail
SEEDS=${SEEDS:-100-102}
TASK_ARGS="--tasks PlanarReach6-v1 --protocol custom"
source "$(dirname "$0")/diagnosis_sweeps.sh"
ALL="--algos ddpp duel_ddpp dqn duel_dqn mdqn"
DDPP="--algos ddpp duel_ddpp"
REPLAY="--algos dqn duel_dqn mdqn"
GAMMA99="--ddpp.gamma 0.99 --dqn.gamma 0.99 --mdqn.gamma 0.99"
HOLD="--ddpp.exploration-hold zeta --dqn.exploration-hold zeta --mdqn.exploration-hold zeta"

# Good data and exploration.
run paper $ALL                                                              # the baseline: own samples only
run demos_every $ALL --demos.episodes-per-iteration 1                       # one planner episode per iteration
run explore_zeta $ALL $HOLD                                                 # temporally-extended exploration
run demos_once $ALL --demos.episodes-per-iteration 1 --demos.iterations 1   # one planner episode in total
run demos_first5 $ALL --demos.episodes-per-iteration 1 --demos.iterations 5 # a handful: one in each of the first 5
# Perception vs RL: the true joint angles, an MLP body.
run joint_angles $ALL --agent-obs joint_angles
# The agents' own knobs.
run gamma99 $ALL $GAMMA99
run eta10 $DDPP --ddpp.eta 10
run eta30 $DDPP --ddpp.eta 30
run subproblems2 $DDPP --ddpp.num-subproblems 2
run cap200 $DDPP --ddpp.max-steps 200 --ddpp.threshold 0.02                 # a threshold that is reached
run cap1000 $DDPP --ddpp.max-steps 1000 --ddpp.threshold 0.02
run replay_ratio $REPLAY --dqn.replay-ratio 1.67 --mdqn.replay-ratio 1.67   # DDPP's 3,500 steps per 2,100 samples
# More samples: 10x the paper's budget, one seed per agent, with the best setting found without
# demonstrations (gamma99: the only one under which an agent beat never-move on every seed).
SEEDS=100 run samples_21k $ALL $GAMMA99 --iterations 140 --dqn.memory-capacity 25000 --mdqn.memory-capacity 25000
