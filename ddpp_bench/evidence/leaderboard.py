"""Leaderboard tables and plots from the runs on disk, with rliable's interval estimates.

``ddpp-bench leaderboard [--runs runs] [--out <folder>] [--tasks ...] [--algos ...]``

Reads ``<runs>/<task>/<algo>/seed_<k>/{metrics.csv,config.json}`` and the reference returns
(``ddpp_bench/data/reference_returns.csv``, from ``ddpp-bench reference``); writes, into
``--out`` (default: the runs folder; it refuses to replace a table holding rows it did not
compute, so ``--tasks`` on a published folder needs an ``--out`` of its own),

- ``leaderboard.csv``: one row per (task, algo) over its seeds;
- ``claims.csv``: the claims of ``ddpp_bench.evidence.claims`` (the paper's and the modern peers'
  questions) tested on every task that has runs of both algorithms;
- ``plots/<task>.png``: mean ± std over seeds of the training and greedy returns per
  episode against samples (the paper's Figs. 5-6), with the reference returns as lines;
- ``plots/<task>_profile.png``: rliable's performance profile of the final greedy
  return (normalized where the task has a planner), with 95% bootstrap bands;
- ``leaderboard.md``: both tables' interval estimates as Markdown, the form the README
  quotes.

Leaderboard columns:

- ``protocol``: the condition the runs were made under (``ddpp_bench.config.PROTOCOLS``). A
  task's runs in one folder must share it, so each protocol is reported from its own ``--runs``
  folder (e.g. ``results/final/paper/``, ``results/final/planner_demos/``); claims carry it too.
- ``final_*``: the last iteration's value, over the seeds that ran furthest (runs still in
  progress, and runs of fewer iterations, are left out with a line on stderr).
  ``*_mean``/``*_std`` over seeds.
- ``auc_*``: the value averaged over every iteration of a run (the area under its learning
  curve divided by its length; higher is better, rewards early learning).
- ``normalized_*``: (R - R_random) / (R_planner - R_random), per seed; blank where the task has
  no planner row in the reference table.
- ``last3_*``: the mean greedy return of the last 3 iterations, a less noisy final score.
- ``*_iqm``, ``*_iqm_ci_low``, ``*_iqm_ci_high``: the interquartile mean over seeds
  (rliable's ``aggregate_iqm``) with its 95% bootstrap percentile interval
  (``ddpp_bench.evidence.stats``), for the final greedy return, the last-3 mean, the greedy AUC, the
  training episodes' AUC (what the paper's curves plot), and each normalized.
- ``random_return``, ``never_move_return``, ``planner_return``, ``ceiling_return``: the reference
  returns (the ceiling: the task's solved state at every step, where it has one).

``made_on.csv``: how many runs of each (task, algo) each machine trained at each commit, as
fields: ``device`` and ``isa`` (their config.json's ``machine``, the latest start's, and the
instruction set torch ran: ``recorded_device_isa``), ``commit`` (the first start's code) and
``runs``. Runs repeat bit for bit only on the same CPU instruction set (docs/reproducing.md).

Claims: the probability of improvement P(better > worse) over seeds (rliable's
``probability_of_improvement``, i.e. the Mann-Whitney U statistic / (n_better·n_worse)) with
its 95% bootstrap interval, resampling the two algorithms' seeds independently. Verdict rule:
"holds" when the interval lies above 0.5, "refuted" when it lies below 0.5, otherwise
"undecided" (``verdict``, one of ``claims.Verdict``'s words; leaderboard.md says at how many
seeds). ``verdict_holm`` is the verdict with the family-wise error held at 5% over the family of every claim tested in the folder (every claim, task and score: Holm's
procedure on the bootstrap p-values). Every bootstrap is seeded (``bootstrap_seed``), so the
CSVs are reproducible. Each claim's row says what it rests on: its seeds and ``bootstrap_draws``;
made_on.csv, where both algorithms' runs were made.
"""

from __future__ import annotations

import statistics
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
import tyro

from ddpp_bench.evidence import stats
from ddpp_bench.agents import AlgoName
from ddpp_bench.evidence.claims import CLAIMS, Verdict
from ddpp_bench.evidence.collect import SCORES, SKIPPED_FIELDS, collect, seed_scores, skipped_path, write_skipped
from ddpp_bench.io import atomic_write_csv, atomic_write_text, check_own_table, check_replaceable
from ddpp_bench.reference_table import REFERENCE_POLICIES, load_reference
from ddpp_bench.run_record import recorded_device_isa
from ddpp_bench.evidence.report import (check_own_figure, check_own_markdown, curves_figure, markdown_tables,
                                       profile_figure, save_figure)
from ddpp_bench.choices import EPISODE_STEPS, TaskId
from ddpp_bench.cli import command

FIELDS = (["task", "algo", "protocol", "seeds", "samples", "final_train_return_mean", "final_train_return_std",
           "final_greedy_return_mean", "final_greedy_return_std", "normalized_score_mean",
           "normalized_score_std", "auc_train_return_mean", "auc_train_return_std"]
          + [f"{name}_iqm{end}" for pair in SCORES.items() for name in pair for end in ("", "_ci_low", "_ci_high")]
          + [f"{policy}_return" for policy in REFERENCE_POLICIES]
          + ["gradient_steps_mean", "wall_seconds_mean"])


CLAIM_FIELDS = ["claim", "task", "protocol", "score", "seeds_better", "seeds_worse", "probability_of_improvement",
                "ci_low", "ci_high", "p_value", "verdict", "verdict_holm", "source", "bootstrap_draws"]
MADE_ON_FIELDS = ["task", "algo", "device", "isa", "commit", "runs"]


@dataclass
class LeaderboardConfig:
    runs: Path = Path("runs")
    """Folder of runs (<runs>/<task>/<algo>/seed_<k>/)."""
    out: Path | None = None
    """Folder of the tables and plots (default: --runs)."""
    tasks: list[TaskId] | None = None
    """Only these tasks (default: every task found)."""
    algos: list[AlgoName] | None = None
    """Only these algos (default: every algo found)."""
    reference: Path | None = None
    """Reference returns (default: the table shipped with the package)."""
    plots: bool = True
    bootstrap_reps: int = 50_000
    """Bootstrap draws per interval estimate (rliable's default; the interval ends then move by
    less than 0.01 with the bootstrap seed)."""
    profile_reps: int = 2_000
    """Bootstrap draws of the performance profiles' bands (rliable's own loop: slow)."""
    bootstrap_seed: int = 0
    """Seed of every bootstrap (numpy's global RNG, which rliable's profiles draw from, is
    restored after)."""

    def __post_init__(self):
        for name in ("bootstrap_reps", "profile_reps"):
            stats.check_draws(name, getattr(self, name))
        stats.check_bootstrap_seed(self.bootstrap_seed)
        for name in ("tasks", "algos"):  # None is every one; an empty list is a slip, not that
            if getattr(self, name) == []:
                raise ValueError(f"--{name} is given no values; name at least one, or leave it out for all")
        if self.out is not None and self.out.exists() and not self.out.is_dir():
            raise ValueError(f"--out {self.out} is a file, not a folder (the tables go into it)")


def _mean_std(values: list[float]) -> tuple[float, float]:
    return statistics.mean(values), statistics.pstdev(values)


def verdict(low: float, high: float) -> Verdict:
    """A claim's verdict from its interval: "holds" above 0.5, "refuted" below, else "undecided"."""
    if low > 0.5:
        return "holds"
    if high < 0.5:
        return "refuted"
    return "undecided"


def made_on(task: str, algo: str, seeds: list[dict]) -> list[dict]:
    """Where and from which code runs were trained: a made_on.csv row (MADE_ON_FIELDS) for each
    device, instruction set and commit their config.json records (the latest start's machine,
    the first start's code), the most runs first."""
    counts = Counter((*recorded_device_isa(s["config"]), s["config"].get("commit", "?")) for s in seeds)
    return [dict(task=task, algo=algo, device=device, isa=isa, commit=commit, runs=n)
            for (device, isa, commit), n in sorted(counts.items(), key=lambda item: (-item[1], item[0]))]


def summarize(found, scores: dict[tuple[str, str], dict[str, np.ndarray]], reference: dict,
              cfg: LeaderboardConfig) -> list[dict]:
    table = []
    for (task, algo), seeds in sorted(found.items()):
        finals = [s["rows"][-1] for s in seeds]
        train = [float(r["train_return_mean"]) for r in finals]
        greedy = scores[(task, algo)]["final_greedy_return"].tolist()
        auc = [statistics.mean(float(r["train_return_mean"]) for r in s["rows"]) for s in seeds]
        row = dict(task=task, algo=algo, protocol=seeds[0]["protocol"], seeds=len(seeds),
                   samples=int(finals[0]["samples"]))
        row["final_train_return_mean"], row["final_train_return_std"] = _mean_std(train)
        normalize = stats.normalizer(task, reference)
        if greedy:
            row["final_greedy_return_mean"], row["final_greedy_return_std"] = _mean_std(greedy)
            if normalize:
                row["normalized_score_mean"], row["normalized_score_std"] = _mean_std([normalize(g) for g in greedy])
            for name, normalized_name in SCORES.items():
                estimate = stats.iqm_interval(scores[(task, algo)][name], cfg.bootstrap_reps, cfg.bootstrap_seed)
                row |= dict(zip((f"{name}_iqm", f"{name}_iqm_ci_low", f"{name}_iqm_ci_high"), estimate))
                if normalize:
                    # The normalization is affine with a positive slope: it maps the IQM and the
                    # percentile interval's ends exactly, so no second bootstrap is needed.
                    iqm, low, high = (normalize(v) for v in estimate)
                    row |= {f"{normalized_name}_iqm": iqm, f"{normalized_name}_iqm_ci_low": min(low, high),
                            f"{normalized_name}_iqm_ci_high": max(low, high)}
        row["auc_train_return_mean"], row["auc_train_return_std"] = _mean_std(auc)
        for policy in REFERENCE_POLICIES:
            row[f"{policy}_return"] = reference.get((task, policy), "")
        row["gradient_steps_mean"] = statistics.mean(float(r["gradient_steps"]) for r in finals)
        row["wall_seconds_mean"] = statistics.mean(float(r["wall_seconds"]) for r in finals)
        table.append({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()})
    return table


MIN_CLAIM_SEEDS = 2


def claim_rows(scores: dict[tuple[str, str], dict[str, np.ndarray]], protocols: dict[str, str],
               table: dict[tuple[str, str], dict], cfg: LeaderboardConfig) -> list[dict]:
    """Each of CLAIMS on each of its tasks where both algorithms have
    evaluated seeds of the same sample budget (``protocols``: each task's protocol, see collect;
    ``table``: each (task, algo)'s leaderboard row, for its samples and where its runs were made)."""
    rows = []
    for claim in CLAIMS:
        for task in claim.tasks:
            if (task, claim.better) not in scores or (task, claim.worse) not in scores:
                continue
            better_row, worse_row = table[(task, claim.better)], table[(task, claim.worse)]
            if better_row["samples"] != worse_row["samples"]:
                print(f"leaderboard: {task}: {claim.better} > {claim.worse} not tested: their runs have "
                      f"{better_row['samples']} and {worse_row['samples']} samples", file=sys.stderr)
                continue
            for name in claim.scores or SCORES:
                better, worse = scores[(task, claim.better)][name], scores[(task, claim.worse)][name]
                if not len(better) or not len(worse):
                    continue
                if min(len(better), len(worse)) < MIN_CLAIM_SEEDS:
                    print(f"leaderboard: {task}: {claim.name} not tested on {name}: {len(better)} and {len(worse)} "
                          f"seeds; a claim needs {MIN_CLAIM_SEEDS} a side (one seed has no spread to resample: "
                          "its interval would be a point)", file=sys.stderr)
                    continue
                p, low, high, p_value = stats.improvement_interval(better, worse, cfg.bootstrap_reps, cfg.bootstrap_seed)
                rows.append(dict(claim=claim.name, task=task, protocol=protocols[task], score=name,
                                 seeds_better=len(better), seeds_worse=len(worse),
                                 probability_of_improvement=round(p, 4), ci_low=round(low, 4), ci_high=round(high, 4),
                                 p_value=round(p_value, 5), verdict=verdict(low, high),
                                 source=claim.source, bootstrap_draws=cfg.bootstrap_reps))
    # The family: every claim tested on every task and score of this folder.
    for row, rejected in zip(rows, stats.holm([r["p_value"] for r in rows])):
        row["verdict_holm"] = (("holds" if row["probability_of_improvement"] > 0.5 else "refuted") if rejected
                               else "undecided")
    return rows


def plot_paths(out_dir: Path, task: str) -> tuple[Path, Path]:
    """A task's learning curves and performance profile."""
    return out_dir / "plots" / f"{task}.png", out_dir / "plots" / f"{task}_profile.png"


def comparable_reference(found: dict[tuple[str, str], list[dict]], reference: dict) -> dict:
    """The reference returns of the tasks whose runs all play the references' episodes
    (EPISODE_STEPS actions): another length's returns are on another scale, so such a task gets
    none (its normalized columns blank, no reference lines), said on stderr."""
    other = {}
    for (task, _), seeds in found.items():
        lengths = {s["config"].get("steps_per_episode", EPISODE_STEPS) for s in seeds} - {EPISODE_STEPS}
        if lengths:
            other[task] = sorted(lengths)
    for task, lengths in other.items():
        print(f"leaderboard: {task}: not normalized, no reference lines: its runs' episodes are "
              f"{', '.join(map(str, lengths))} steps, the references' {EPISODE_STEPS}", file=sys.stderr)
    return {key: value for key, value in reference.items() if key[0] not in other}


def build(cfg: LeaderboardConfig) -> list[dict]:
    found, skipped = collect(cfg.runs, cfg.tasks, cfg.algos)
    reference = comparable_reference(found, load_reference(cfg.reference))
    scores = {pair: seed_scores(seeds) for pair, seeds in found.items()}
    table = summarize(found, scores, reference, cfg)
    protocols = {task: seeds[0]["protocol"] for (task, _), seeds in found.items()}
    claims = claim_rows(scores, protocols, {(row["task"], row["algo"]): row for row in table}, cfg)
    out_dir = cfg.runs if cfg.out is None else cfg.out
    out, claims_path, made_on_path = out_dir / "leaderboard.csv", out_dir / "claims.csv", out_dir / "made_on.csv"
    machines = [row for (task, algo), seeds in sorted(found.items()) for row in made_on(task, algo, seeds)]
    check_replaceable(out, table, ("task", "algo"))  # all checked before any is written
    check_replaceable(claims_path, claims, ("claim", "task", "score"))
    check_replaceable(made_on_path, machines, ("task", "algo", "device", "isa", "commit"))
    check_own_table(skipped_path(out), SKIPPED_FIELDS)
    check_own_markdown(out_dir / "leaderboard.md")
    figures = {}  # path -> figure: every output is made (and checked) before any is written
    if cfg.plots:
        matplotlib.use("Agg")  # files only, no display
        for task in sorted({t for t, _ in found}):
            curves, profile = plot_paths(out_dir, task)
            for path in (curves, profile):
                check_own_figure(path)
            figures[curves] = curves_figure(task, found, reference)
            figures[profile] = profile_figure(task, scores, reference, cfg.profile_reps, cfg.bootstrap_seed)
    markdown = markdown_tables(table, claims, machines)
    atomic_write_csv(out, table, FIELDS)
    print(f"wrote {out} ({len(table)} rows)")
    for row in table:
        score = row.get("normalized_score_iqm")
        print(f"  {row['task']:<18} {row['algo']:<10} seeds {row['seeds']}  last iteration's greedy evaluation "
              f"{row.get('final_greedy_return_mean', float('nan')):8.3f} ± {row.get('final_greedy_return_std', 0):.3f}"
              + (f"  normalized IQM {score:.3f} [{row['normalized_score_iqm_ci_low']:.3f}, "
                 f"{row['normalized_score_iqm_ci_high']:.3f}]" if score is not None else ""))
    atomic_write_csv(claims_path, claims, CLAIM_FIELDS)
    print(f"wrote {claims_path} ({len(claims)} rows)")
    atomic_write_csv(made_on_path, machines, MADE_ON_FIELDS)
    print(f"wrote {made_on_path} ({len(machines)} rows)")
    atomic_write_text(out_dir / "leaderboard.md", markdown)
    print(f"wrote {out_dir / 'leaderboard.md'}")
    write_skipped(skipped_path(out), skipped)
    for row in claims:
        print(f"  {row['task']:<18} {row['claim']:<22} {row['score']:<20} P = {row['probability_of_improvement']:.2f} "
              f"[{row['ci_low']:.2f}, {row['ci_high']:.2f}]: {row['verdict']}")
    for path, fig in figures.items():
        if fig is not None:  # no profile without greedy scores
            print(f"wrote {save_figure(fig, path)}")
    return table


@command
def main() -> None:
    build(tyro.cli(LeaderboardConfig))


if __name__ == "__main__":
    main()
