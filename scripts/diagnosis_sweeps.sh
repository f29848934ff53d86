# Sourced by scripts/diagnose_*.sh (not run on its own): the repository root as the working
# folder, the settings every diagnosis shares, and `run NAME ARGS...`, one resumable sweep per
# experiment under $OUT/NAME (finished runs skipped, partial ones resumed), so a script can be
# killed and rerun. Each script sets TASK_ARGS (its task and protocol) and its SEEDS default
# before sourcing this; ONLY="a b" runs only the experiments named, WORKERS the parallel runs.
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-results/diagnosis}
WORKERS=${WORKERS:-2}
run() { name=$1; shift
        if [[ -n "${ONLY:-}" && " $ONLY " != *" $name "* ]]; then return; fi
        $PY -m ddpp_bench.sweep $TASK_ARGS --seeds "$SEEDS" --workers "$WORKERS" --out-root "$OUT/$name" "$@"; }
