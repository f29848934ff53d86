"""Summary of the diagnosis runs (results/DIAGNOSIS.md, docs/results.md): a row per
(experiment, task, algo).

``ddpp-bench diagnosis [--runs runs/diagnosis]``

Reads every ``<runs>/<experiment>/<task>/<algo>/seed_<k>/metrics.csv`` (the sweeps of
``scripts/diagnose_reach.sh`` and ``scripts/diagnose_cloth.sh``) and writes
``<runs>/summary.csv``: over the finished seeds of each (experiment, task, algo), the final
greedy return (mean, std, min, max), how many seeds beat never moving (the return of holding
the start pose, the reference table's never_move row), the mean greedy return of the last 5
iterations and how many seeds beat never moving on it (the tuner's objective: a greedy policy
can jump between iterations), the best greedy return of any iteration, the closest any
training episode came to the target, the final start-state value against the planner's
return-to-go, and for the DDPP family the last sub-problem loss average (median and largest
over seeds: a diverging fit shows there first). Runs still in progress are left out
(``seeds_running``).
"""

from __future__ import annotations

import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from ddpp_bench.evidence.collect import SKIPPED_FIELDS, Skipped, checked_runs, skipped_path, write_skipped
from ddpp_bench.io import atomic_write_csv, check_own_table, check_replaceable
from ddpp_bench.reference_table import load_reference
from ddpp_bench.cli import command

# How far above the never-move return a greedy return must be to beat it: a run that holds still
# sums 30 float32 rewards, which lands up to about 1e-5 from the table's exact return (-9.509996
# against -9.51 on PlanarReach), and any move that beats standing still gains far more than this.
NEVER_MOVE_TOLERANCE = 1e-3
CLOSEST_COLUMN = "train_min_l1_dist"  # the smallest tip-to-target distance of an iteration's training
DIAGNOSED = ("start_value", "start_policy_entropy")  # optional metrics columns the summary reads
FIELDS = ["experiment", "task", "algo", "seeds", "seeds_running", "samples", "greedy_final_mean", "greedy_final_std",
          "greedy_final_min", "greedy_final_max", "seeds_beating_never_move", "greedy_last5_mean",
          "seeds_last5_beating_never_move", "greedy_best_iteration_mean",
          "train_return_final_mean", "closest_l1_dist_mean", "start_value_final_mean", "planner_start_value",
          "start_policy_entropy_final_mean", "subproblem_end_loss_final_median",
          "subproblem_end_loss_final_max", "gradient_steps", "wall_seconds_mean", "commits"]


@dataclass
class DiagnosisConfig:
    runs: Path = Path("runs/diagnosis")
    """Folder of experiments: <runs>/<experiment>/<task>/<algo>/seed_<k>/."""
    out: Path | None = None
    """The summary table to write (default: <runs>/summary.csv)."""
    reference: Path | None = None
    """Reference returns (default: the table shipped with the package): never moving's."""


def _mean(values: list[float]) -> float:
    return round(statistics.mean(values), 4)


def summarize(cfg: DiagnosisConfig) -> list[dict]:
    if not cfg.runs.is_dir():
        raise SystemExit(f"no diagnosis folder {cfg.runs}; run scripts/diagnose_reach.sh or "
                         "scripts/diagnose_cloth.sh first")
    groups: dict[tuple[str, str, str], list[Path]] = {}
    for seed_dir in sorted(cfg.runs.glob("*/*/*/seed_*")):  # a file among them is skipped, saying so
        key = (seed_dir.parents[2].name, seed_dir.parents[1].name, seed_dir.parent.name)
        groups.setdefault(key, []).append(seed_dir)
    if not groups:
        raise SystemExit(f"no runs under {cfg.runs}: a diagnosis folder holds <experiment>/<task>/<algo>/seed_<k>/ "
                         "(a leaderboard's runs folder is read by ddpp-bench leaderboard)")
    reference = load_reference(cfg.reference)
    table, skipped = [], []
    for (experiment, task, algo), seed_dirs in sorted(groups.items()):
        checked, left_out = checked_runs(seed_dirs)
        finished = []
        for run in checked:
            if run.finished and (missing := [c for c in DIAGNOSED if not run.rows[-1].get(c)]):
                left_out.append(Skipped(run.dir, "metrics.csv", f"no {', '.join(missing)} in its last row; "
                                                                "the diagnosis reads them"))
            else:
                finished.append(dict(rows=run.rows, config=run.record) if run.finished else None)
        for s in left_out:
            print(s.line(), file=sys.stderr)
        skipped += left_out
        done = [(run["rows"], run["config"]) for run in finished if run is not None]
        if not done:
            continue
        final = [rows[-1] for rows, _ in done]
        greedy = [float(r["greedy_return"]) for r in final]
        last5 = [statistics.mean(float(r["greedy_return"]) for r in rows[-5:]) for rows, _ in done]
        row = dict(experiment=experiment, task=task, algo=algo, seeds=len(done), seeds_running=len(finished) - len(done),
                   samples=int(final[0]["samples"]), greedy_final_mean=_mean(greedy),
                   greedy_final_std=round(statistics.pstdev(greedy), 4), greedy_final_min=min(greedy),
                   greedy_final_max=max(greedy),
                   greedy_last5_mean=_mean(last5),
                   greedy_best_iteration_mean=_mean([max(float(r["greedy_return"]) for r in rows) for rows, _ in done]),
                   train_return_final_mean=_mean([float(r["train_return_mean"]) for r in final]),
                   start_value_final_mean=_mean([float(r["start_value"]) for r in final]),
                   planner_start_value=final[0]["planner_start_value"],
                   start_policy_entropy_final_mean=_mean([float(r["start_policy_entropy"]) for r in final]),
                   gradient_steps=_mean([float(r["gradient_steps"]) for r in final]),
                   wall_seconds_mean=_mean([float(r["wall_seconds"]) for r in final]),
                   commits=" ".join(sorted({c.get("commit", "unrecorded") for _, c in done})))
        if final[0].get("subproblem_end_loss"):  # the DDPP family's sub-problems
            losses = [float(r["subproblem_end_loss"]) for r in final]
            row["subproblem_end_loss_final_median"] = round(statistics.median(losses), 4)
            row["subproblem_end_loss_final_max"] = round(max(losses), 4)
        never_move = reference.get((task, "never_move"))
        if never_move is not None:  # the tasks where standing still is a policy to beat
            row["seeds_beating_never_move"] = sum(g > never_move + NEVER_MOVE_TOLERANCE for g in greedy)
            row["seeds_last5_beating_never_move"] = sum(g > never_move + NEVER_MOVE_TOLERANCE for g in last5)
            # the reaching tasks' exploration column (their exploration_metric), read from the rows
            row["closest_l1_dist_mean"] = _mean([min(float(r[CLOSEST_COLUMN]) for r in rows) for rows, _ in done])
        table.append(row)
    out = cfg.runs / "summary.csv" if cfg.out is None else cfg.out
    check_replaceable(out, table, ("experiment", "task", "algo"))
    check_own_table(skipped_path(out), SKIPPED_FIELDS)
    atomic_write_csv(out, table, FIELDS)
    print(f"wrote {out} ({len(table)} rows)")
    write_skipped(skipped_path(out), skipped)
    for r in table:
        print(f"  {r['experiment']:<14} {r['algo']:<10} {r['seeds']} seeds  greedy {r['greedy_final_mean']:8.3f} "
              f"± {r['greedy_final_std']:.3f}  beat never-move {r.get('seeds_beating_never_move', '-')}/{r['seeds']}"
              f"  closest {r.get('closest_l1_dist_mean', '-')}")
    return table


@command
def main() -> None:
    summarize(tyro.cli(DiagnosisConfig))


if __name__ == "__main__":
    main()
