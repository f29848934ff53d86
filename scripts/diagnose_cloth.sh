#!/usr/bin/env bash
# Why bootstrapped DDPP's sub-problems diverge on the cloth at the config defaults
# (docs/results.md, the explore_cloth stage): the same agent with its priors off, and with one
# head and no prior (DDPP's rule on an ensemble of one), beside the defaults. Tuning seeds only
# (100-101 unless SEEDS says otherwise; reported seeds are 0-4), the paper's cloth schedule.
# ONLY, WORKERS, PY, OUT and how a rerun resumes: scripts/diagnosis_sweeps.sh.
set -euo pipefail
SEEDS=${SEEDS:-100-101}
TASK_ARGS="--tasks FlipCloth-v0 --protocol paper --algos bootstrapped_ddpp"
source "$(dirname "$0")/diagnosis_sweeps.sh"

run cloth_boot_ddpp                                                      # the config defaults: K = 10, β = 10
run cloth_boot_ddpp_no_prior --boot-ddpp.prior-scale 0                   # the same heads without their priors
run cloth_boot_ddpp_one_head --boot-ddpp.heads 1 --boot-ddpp.prior-scale 0  # one head, no prior: DDPP's own rule
