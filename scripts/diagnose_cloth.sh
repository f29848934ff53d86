#!/usr/bin/env bash
# Why bootstrapped DDPP's sub-problems diverge on the cloth at the config defaults
# (docs/results.md, the explore_cloth stage): the same agent with its priors off, and with one
# head and no prior (DDPP's rule on an ensemble of one), beside the defaults. Tuning seeds only
# (100-101; reported seeds are 0-4), the paper's cloth schedule. Each experiment is a resumable
# sweep under results/diagnosis/<name>/ (finished runs skipped, partial ones resumed); ONLY="..."
# runs only the experiments named, SEEDS and WORKERS as in scripts/diagnose_reach.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-results/diagnosis}
SEEDS=${SEEDS:-100-101}
WORKERS=${WORKERS:-2}
run() { name=$1; shift
        if [[ -n "${ONLY:-}" && " $ONLY " != *" $name "* ]]; then return; fi
        $PY -m ddpp_bench.sweep --tasks FlipCloth-v0 --seeds "$SEEDS" --workers "$WORKERS" --protocol paper \
          --algos bootstrapped_ddpp --out-root "$OUT/$name" "$@"; }

run cloth_boot_ddpp                                                    # the config defaults: K = 10, β = 10
run cloth_boot_ddpp_no_prior --boot-ddpp.prior-scale 0                 # the same heads without their priors
run cloth_boot_ddpp_one_head --boot-ddpp.heads 1 --boot-ddpp.prior-scale 0  # one head, no prior: DDPP's own rule
