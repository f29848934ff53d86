"""What a runs folder holds: its finished runs by (task, algo), and their per-seed scores. The
one definition of a finished run that the leaderboard and the diagnosis share."""

from __future__ import annotations

import statistics
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddpp_bench.agents import AlgoName, config_type
from ddpp_bench.agents.configs import completed_config
from ddpp_bench.choices import TaskId, check_choice
from ddpp_bench.evidence.claims import STABILITY
from ddpp_bench.io import atomic_write_csv
from ddpp_bench.config import CONFIG_FIELDS, IDENTITY_FIELDS
from ddpp_bench.run_record import CheckedRun, InvalidRun, checked_run, differing_settings, recorded_protocol


# Per-seed scores with an IQM and its interval in the leaderboard: (raw name, normalized name).
# The training episodes' AUC is what the paper's learning curves plot (total reward per episode
# while learning, docs/method.md §5-6); the greedy ones are this benchmark's evaluation.
SCORES = {"final_greedy_return": "normalized_score", "last3_greedy_return": "normalized_last3",
          "auc_greedy_return": "normalized_auc",
          "auc_train_return": "normalized_auc_train"}
CLAIM_SCORES = (*SCORES, STABILITY)  # every score a claim may be tested on


@dataclass(frozen=True)
class Skipped:
    """A run folder left out because its records failed the checks: the file at fault, and why."""

    run: Path
    file: str
    why: str

    @classmethod
    def of(cls, run: Path, err: InvalidRun) -> "Skipped":
        return cls(run, err.path.name if err.path.parent == run else str(err.path), err.why)

    def line(self) -> str:
        return f"skipped: {self.run}: {self.file}: {self.why}"


SKIPPED_FIELDS = ["run", "file", "why"]


def skipped_path(table: Path) -> Path:
    """Where a table's skipped runs are listed: beside it, <table>_skipped.csv."""
    return table.with_name(f"{table.stem}_skipped.csv")


def write_skipped(path: Path, skipped: list[Skipped]) -> None:
    """The skipped runs, one row each; no file when none was skipped (an earlier build's is
    removed: the caller's check_own_table found it to be one)."""
    if skipped:
        atomic_write_csv(path, [dict(run=str(s.run), file=s.file, why=s.why) for s in skipped], SKIPPED_FIELDS)
        print(f"wrote {path} ({len(skipped)} skipped run(s): never averaged)")
    elif path.exists():
        path.unlink()
        print(f"removed {path}: no run was skipped this time")


def checked_runs(seed_dirs: list[Path]) -> tuple[list[CheckedRun], list[Skipped]]:
    """The run folders (<runs>/<task>/<algo>/seed_<k>) that pass checked_run, and those skipped:
    failing it (a copy or a move among them: a record naming another task, algorithm or seed than
    the path), not a folder, or holding a link to another run's metrics.csv. A skipped run is
    judged by where it lies, since its record cannot be trusted."""
    checked, skipped, by_file = [], [], {}
    for seed_dir in seed_dirs:
        if not seed_dir.is_dir():
            skipped.append(Skipped(seed_dir, seed_dir.name, "is a file, not a run folder"))
            continue
        try:
            run = checked_run(seed_dir)
        except InvalidRun as err:
            skipped.append(Skipped.of(seed_dir, err))
            continue
        file = (seed_dir / "metrics.csv").resolve()  # a link to another run's file
        if file in by_file:
            skipped.append(Skipped(seed_dir, "metrics.csv", f"is {by_file[file]}'s (a link), not another run"))
            continue
        by_file[file] = seed_dir
        checked.append(run)
    checked.sort(key=lambda r: r.dir)
    return checked, skipped


def collect(runs: Path, tasks: list[str] | None = None, algos: list[str] | None = None
            ) -> tuple[dict[tuple[str, str], list[dict]], list[Skipped]]:
    """{(task, algo): [per-seed {"seed", "rows": metrics rows, "config": config.json, "protocol"}]}:
    the finished runs under ``runs`` (of ``tasks`` and ``algos``, default all), each (task, algo)
    over the seeds that ran furthest; and the run folders skipped because they fail checked_run
    (or repeat a seed), each printed as "skipped: <run>: <why>" on stderr. A skipped run is never
    averaged, and it never decides which other runs are kept."""
    try:
        for what, wanted, choices in (("task", tasks, TaskId), ("algo", algos, AlgoName)):
            for value in wanted or []:
                check_choice(value, choices, what)
    except ValueError as err:  # this CLI reports every bad input as an exit message
        raise SystemExit(str(err)) from None
    if not runs.is_dir():
        raise SystemExit(f"no runs folder {runs}; train first (python -m ddpp_bench.run ...)")
    found: dict[tuple[str, str], list[dict]] = defaultdict(list)
    unfinished = []
    seed_dirs = [d for d in sorted(runs.glob("*/*/seed_*"))
                 if not ((tasks and d.parent.parent.name not in tasks) or (algos and d.parent.name not in algos))]
    checked, skipped = checked_runs(seed_dirs)
    for run in checked:
        task, algo = run.record["task"], run.record["algo"]  # where the folder lies (checked_runs)
        if not run.finished:
            unfinished.append(f"{run.dir} ({len(run.rows)} of {run.record['iterations']} iterations)")
            continue
        found[(task, algo)].append(dict(seed=run.dir.name, rows=run.rows, config=run.record,
                                        protocol=recorded_protocol(run.record)))
    for s in skipped:
        print(s.line(), file=sys.stderr)
    if unfinished:
        print(f"leaderboard: {len(unfinished)} unfinished run(s) left out: {'; '.join(unfinished)}", file=sys.stderr)
    # A row is one setting's seeds: runs of other settings (another learning rate, schedule,
    # observation) in the same folder would be averaged with them.
    for (task, algo), seeds in found.items():
        settings = [run_settings(s["config"]) for s in seeds]
        if diff := next((differing_settings(settings[0], other) for other in settings[1:]
                         if other != settings[0]), None):
            other = next(s for s, kind in zip(seeds, settings) if kind != settings[0])
            raise SystemExit(f"{runs}/{task}/{algo} mixes runs of other settings ({', '.join(diff)} differ between "
                             f"{seeds[0]['seed']} and {other['seed']}); give each setting its own runs folder")
    # Rows and claims compare runs of one condition: each protocol has its own --runs folder.
    protocols = defaultdict(set)
    for (task, _), seeds in found.items():
        protocols[task] |= {s["protocol"] for s in seeds}
    for task, names in protocols.items():
        if len(names) > 1:
            raise SystemExit(f"{runs}/{task} mixes runs of protocols {', '.join(sorted(names))}; "
                             "give each protocol its own runs folder")
    if not found:
        raise SystemExit(f"no finished runs under {runs}" + (" for the given --tasks/--algos" if tasks or algos else "")
                         + (f" ({len(skipped)} skipped)" if skipped else ""))
    return {pair: longest_runs(pair, seeds) for pair, seeds in found.items()}, skipped


def run_settings(record: dict) -> dict:
    """What a run was made with besides its seed (RunConfig.identity()'s settings), from its
    config.json, which may be older than a field: an agent's new fields take their defaults,
    the behaviour from before them."""
    agent = config_type(record["algo"])
    return {k: record.get(k) for k in IDENTITY_FIELDS if k != "seed"} | {
        "demos": record.get("demos"), "agent": completed_config(agent, record.get(CONFIG_FIELDS[agent], {}))}


def longest_runs(pair: tuple[str, str], seeds: list[dict]) -> list[dict]:
    """The seeds that ran furthest, so every figure of a (task, algo) is over the same samples;
    the shorter runs are left out, saying so."""
    longest = max(len(s["rows"]) for s in seeds)
    shorter = [s["seed"] for s in seeds if len(s["rows"]) < longest]
    if shorter:
        print(f"leaderboard: {pair[0]} {pair[1]}: {len(shorter)} run(s) of fewer than {longest} iterations "
              f"left out ({', '.join(shorter)})", file=sys.stderr)
    return [s for s in seeds if len(s["rows"]) == longest]


def seed_scores(seeds: list[dict]) -> dict[str, np.ndarray]:
    """Per seed with greedy evaluations: the final greedy return, the mean greedy return of the
    last 3 iterations (rliable's advice for a noisy final score), the greedy AUC (the mean
    greedy return over all iterations), the training episodes' AUC and STABILITY, as arrays over
    seeds."""
    evaluated = [s["rows"] for s in seeds if s["rows"][-1]["greedy_return"] != ""]
    def auc(column):
        return np.array([statistics.mean(float(r[column]) for r in rows) for rows in evaluated])
    return {"final_greedy_return": np.array([float(rows[-1]["greedy_return"]) for rows in evaluated]),
            "last3_greedy_return": np.array([statistics.mean(float(r["greedy_return"]) for r in rows[-3:])
                                             for rows in evaluated]),
            "auc_greedy_return": auc("greedy_return"), "auc_train_return": auc("train_return_mean"),
            STABILITY: np.array([-largest_drop([float(r["greedy_return"]) for r in rows]) for rows in evaluated])}


def largest_drop(curve: list[float]) -> float:
    """The largest fall of ``curve`` from one point to the next (0 when it never falls)."""
    return max([0.0] + [before - after for before, after in zip(curve, curve[1:])])
