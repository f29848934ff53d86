"""The reference returns table (``ddpp-bench reference`` computes it; a copy ships with
the package): the random, never-move and planner returns per task that the leaderboard's
normalized score stands on, the reaching planner's plan, and a task's physical ceiling. Read without torch or the
simulator."""

from __future__ import annotations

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


def planner_plan(task: str, path: Path | None = None) -> list[int] | None:
    """The planner's action sequence for ``task`` from the reference table (default: the one
    shipped with the package; None if absent, or where the planner has no one plan: the cloth's
    plans per episode)."""
    path = REFERENCE_RETURNS if path is None else Path(path)
    if not path.exists():
        return None
    for row in read_csv(path):
        if row["task"] == task and row["policy"] == "planner":
            if "plan" not in row:
                raise SystemExit(f"{path} has no plan column (a table from before it had one): recompute it with "
                                 f"ddpp-bench reference --tasks {task} --out {path}")
            return [int(a) for a in row["plan"].split()] or None
    return None


def load_reference(path: Path | None = None) -> dict[tuple[str, str], float]:
    """{(task, policy): return_mean} from the reference table (default: the one shipped with the
    package; {} if it does not exist)."""
    path = REFERENCE_RETURNS if path is None else Path(path)
    if not path.exists():
        return {}
    return {(r["task"], r["policy"]): float(r["return_mean"]) for r in read_csv(path)}
