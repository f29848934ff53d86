"""The reference returns table (``ddpp-bench reference`` computes it; a copy ships with
the package): the random, never-move and planner returns per task that the leaderboard's
normalized score stands on, the reaching planner's plan, and a task's physical ceiling. Read without torch or the
simulator."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Literal, get_args

from ddpp_bench.io import read_csv
from ddpp_bench.package_data import package_file

# "plan": the reaching planners' action sequence, space-separated actions (blank for the others);
# "settings": how a row was computed, for people.
FIELDS = ["task", "policy", "episodes", "return_mean", "return_std", "settings", "plan"]
REFERENCE_RETURNS = package_file("data", "reference_returns.csv")
# "greedy_planner": the cloth planner at depth 1 (the best next reward), a row beside the planner
Policy = Literal["random", "never_move", "planner", "greedy_planner", "ceiling"]
REFERENCE_POLICIES: tuple[str, ...] = get_args(Policy)


def read_reference(path: Path | None = None) -> list[dict[str, str]]:
    """The reference table's rows (default: the one shipped with the package), refused
    (SystemExit naming the file and what a reference table holds) if a named file is missing,
    unreadable, lacks the columns, or holds a row whose policy is unknown, whose return is not a
    finite number, or of a task and policy another row has: a table given by name is never
    silently ignored."""
    path = REFERENCE_RETURNS if path is None else Path(path)
    expected = f"a reference table (ddpp-bench reference: the columns {','.join(FIELDS)})"
    try:
        rows = read_csv(path)
        with open(path, newline="") as f:
            header = next(csv.reader(f), [])
    except FileNotFoundError:
        raise SystemExit(f"reference table {path} does not exist; give {expected}") from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise SystemExit(f"reference table {path} is unreadable ({type(err).__name__}: {err}); give {expected}") from None
    if missing := [c for c in ("task", "policy", "return_mean") if c not in header]:
        raise SystemExit(f"{path} is not {expected}: no {', '.join(missing)} column")
    seen = {}
    for line, row in enumerate(rows, start=2):
        if (row["task"], row["policy"]) in seen:  # which of two returns would count is anyone's guess
            raise SystemExit(f"{path}, line {line}: a second row of {row['task']} {row['policy']} (the first on line "
                             f"{seen[row['task'], row['policy']]}); a reference table holds one per task and policy")
        seen[row["task"], row["policy"]] = line
        if row["policy"] not in REFERENCE_POLICIES:
            raise SystemExit(f"{path}, line {line}: policy {row['policy']!r} is none of {', '.join(REFERENCE_POLICIES)}")
        try:
            finite = math.isfinite(float(row["return_mean"]))
        except (TypeError, ValueError):
            finite = False
        if not finite:
            raise SystemExit(f"{path}, line {line}: return_mean {row['return_mean']!r} is not a finite number")
    return rows


def planner_plan(task: str, path: Path | None = None) -> list[int] | None:
    """The planner's action sequence for ``task`` from the reference table (default: the one
    shipped with the package; None if absent, or where the planner has no one plan: the cloth's
    plans per episode)."""
    for row in read_reference(path):
        if row["task"] == task and row["policy"] == "planner":
            if "plan" not in row:
                path = REFERENCE_RETURNS if path is None else path
                raise SystemExit(f"{path} has no plan column (a table from before it had one): recompute it with "
                                 f"ddpp-bench reference --tasks {task} --out {path}")
            if not all(a.isdigit() for a in row["plan"].split()):
                raise SystemExit(f"{path or REFERENCE_RETURNS}: {task}'s planner plan {row['plan']!r} is not "
                                 "space-separated action indices")
            return [int(a) for a in row["plan"].split()] or None
    return None


def load_reference(path: Path | None = None) -> dict[tuple[str, str], float]:
    """{(task, policy): return_mean} from the reference table (read_reference: default, the one
    shipped with the package)."""
    return {(r["task"], r["policy"]): float(r["return_mean"]) for r in read_reference(path)}
