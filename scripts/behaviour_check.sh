#!/usr/bin/env bash
# Behaviour unchanged? The same fixed set of short runs at two commits, their metrics.csv compared
# (wall time aside): every algorithm on PlanarReach6-v1 under `paper`, DDPP and DQN on
# PlanarReach15-v1 under `planner_demos`, and Duel DQN on FlipCloth-v0.
#   scripts/behaviour_check.sh BASE [HEAD]     (HEAD defaults to HEAD; about 10 CPU-minutes)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
BASE="${1:?usage: scripts/behaviour_check.sh BASE [HEAD]}"; HEAD="${2:-HEAD}"
WORK="$(mktemp -d)"
trap 'git -C "$ROOT" worktree remove --force "$WORK/base" 2>/dev/null; git -C "$ROOT" worktree remove --force "$WORK/head" 2>/dev/null; rm -rf "$WORK"' EXIT

ALGOS="dqn duel_dqn ddpp duel_ddpp mdqn drq duel_ddpp_aug bootstrapped_ddpp bootstrapped_dqn bootstrapped_ddpp_rnd bootstrapped_dqn_rnd"
SHORT="--iterations 2 --episodes-per-iteration 2 --steps-per-episode 8 --sim-backend cpu --device cpu"
SMALL=""
for group in dqn drq mdqn boot-dqn boot-dqn-rnd; do SMALL+=" --$group.learning-starts 8 --$group.batch-size 8"; done

runs() {  # runs <tree> <out>; each run's failure ends it (set -e does not act in a || list)
  cd "$1"
  for algo in $ALGOS; do
    "$PY" -m ddpp_bench.run --task PlanarReach6-v1 --algo "$algo" $SHORT $SMALL --out-root "$2/paper" || return 1
  done
  for algo in ddpp dqn; do
    "$PY" -m ddpp_bench.run --task PlanarReach15-v1 --algo "$algo" $SHORT $SMALL --protocol planner_demos \
      --out-root "$2/planner_demos" || return 1
  done
  "$PY" -m ddpp_bench.run --task FlipCloth-v0 --algo duel_dqn --iterations 2 --episodes-per-iteration 1 \
    --steps-per-episode 4 --eval-episodes 1 --dqn.learning-starts 2 --dqn.batch-size 2 --sim-backend cpu \
    --device cpu --out-root "$2/cloth" || return 1
}

for side in base head; do
  rev=$([ "$side" = base ] && echo "$BASE" || echo "$HEAD")
  git -C "$ROOT" worktree add -q --detach "$WORK/$side" "$rev"
  echo "training the short runs at $(git -C "$WORK/$side" log --oneline -1)"
  (runs "$WORK/$side" "$WORK/out_$side") > "$WORK/$side.log" 2>&1 || { tail -20 "$WORK/$side.log"; exit 1; }
done
"$PY" - "$WORK/out_base" "$WORK/out_head" <<'PYEOF'
import csv, sys
from pathlib import Path
base, head = map(Path, sys.argv[1:])
differ, added = [], set()
runs = sorted(p.relative_to(base) for p in base.rglob("metrics.csv"))
for run in runs:
    tables = [list(csv.DictReader(open(root / run))) for root in (base, head)]
    # a column only one commit writes is new (or gone), not a change of behaviour: named, not compared
    shared = set(tables[0][0]) & set(tables[1][0]) - {"wall_seconds"}
    added |= set(tables[0][0]) ^ set(tables[1][0])
    rows = [[{k: r[k] for k in shared} for r in table] for table in tables]
    if rows[0] != rows[1]:
        differ.append(str(run.parent))
if added:
    print(f"columns only one commit writes (not compared): {', '.join(sorted(added))}")
print(f"{len(runs)} runs compared, {len(differ)} differ" + (": " + ", ".join(differ) if differ else ""))
sys.exit(1 if differ or len(runs) != 14 else 0)
PYEOF
