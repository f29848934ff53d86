"""Leaderboard table and learning-curve plots from the runs on disk.

``python -m ddpp_bench.leaderboard [--runs runs] [--tasks ...] [--algos ...]``

Reads ``<runs>/<task>/<algo>/seed_<k>/{metrics.csv,config.json}`` and the reference returns
(``runs/reference_returns.csv``, from ``python -m ddpp_bench.reference``); writes
``<runs>/leaderboard.csv`` with one row per (task, algo) over its seeds, and
``<runs>/plots/<task>.png``: mean ± std over seeds of the training and greedy returns per
episode against samples (the paper's Figs. 5-6), with the random and planner returns as lines.

- ``final_*``: the last iteration's value, over the seeds that ran furthest (runs still in
  progress are left out).
- ``normalized_score``: (greedy return - R_random) / (R_planner - R_random), per seed.
- ``auc_train_return``: the training return per episode averaged over the whole run (the area
  under the learning curve divided by its length; higher is better, rewards early learning).
"""

from __future__ import annotations

import json
import statistics
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import tyro

from ddpp_bench.agents import AGENTS
from ddpp_bench.envs import TASKS
from ddpp_bench.io import atomic_write_csv, read_csv
from ddpp_bench.reference import load_reference

FIELDS = ["task", "algo", "seeds", "samples", "final_train_return_mean", "final_train_return_std",
          "final_greedy_return_mean", "final_greedy_return_std", "normalized_score_mean",
          "normalized_score_std", "auc_train_return_mean", "auc_train_return_std",
          "gradient_steps_mean", "wall_seconds_mean", "device", "commit"]


@dataclass
class LeaderboardConfig:
    runs: Path = Path("runs")
    """Folder of runs (<runs>/<task>/<algo>/seed_<k>/)."""
    tasks: list[str] | None = None
    """Only these tasks (default: every task found)."""
    algos: list[str] | None = None
    """Only these algos (default: every algo found)."""
    reference: Path = Path("runs/reference_returns.csv")
    plots: bool = True


def _mean_std(values: list[float]) -> tuple[float, float]:
    return statistics.mean(values), statistics.pstdev(values)


def collect(cfg: LeaderboardConfig) -> dict[tuple[str, str], list[dict]]:
    """{(task, algo): [per-seed {"rows": metrics rows, "config": config.json}]}."""
    for name, wanted, valid in (("task", cfg.tasks, TASKS), ("algo", cfg.algos, tuple(AGENTS))):
        for w in wanted or []:
            if w not in valid:
                raise SystemExit(f"unknown {name} '{w}'; valid: {', '.join(valid)}")
    if not cfg.runs.is_dir():
        raise SystemExit(f"no runs folder {cfg.runs}; train first (python -m ddpp_bench.run ...)")
    found: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for metrics in sorted(cfg.runs.glob("*/*/seed_*/metrics.csv")):
        seed_dir = metrics.parent
        task, algo = seed_dir.parent.parent.name, seed_dir.parent.name
        if (cfg.tasks and task not in cfg.tasks) or (cfg.algos and algo not in cfg.algos):
            continue
        rows = read_csv(metrics)
        if not rows:
            continue
        config_path = seed_dir / "config.json"
        config = json.loads(config_path.read_text()) if config_path.exists() else {}
        found[(task, algo)].append(dict(seed=seed_dir.name, rows=rows, config=config))
    if not found:
        raise SystemExit(f"no runs with metrics under {cfg.runs}" + (" for the given --tasks/--algos"
                                                                   if cfg.tasks or cfg.algos else ""))
    return found


def longest_runs(seeds: list[dict]) -> list[dict]:
    """The seeds that ran furthest (a run still in progress or cut short is left out, so every
    figure of a (task, algo) is over the same samples)."""
    longest = max(len(s["rows"]) for s in seeds)
    return [s for s in seeds if len(s["rows"]) == longest]


def summarize(found, reference: dict) -> list[dict]:
    table = []
    for (task, algo), seeds in sorted(found.items()):
        seeds_done = longest_runs(seeds)
        finals = [s["rows"][-1] for s in seeds_done]
        train = [float(r["train_return_mean"]) for r in finals]
        greedy = [float(r["greedy_return"]) for r in finals if r["greedy_return"] != ""]
        auc = [statistics.mean(float(r["train_return_mean"]) for r in s["rows"]) for s in seeds_done]
        row = dict(task=task, algo=algo, seeds=len(seeds_done), samples=int(finals[0]["samples"]))
        row["final_train_return_mean"], row["final_train_return_std"] = _mean_std(train)
        if greedy:
            row["final_greedy_return_mean"], row["final_greedy_return_std"] = _mean_std(greedy)
        r_rand, r_plan = reference.get((task, "random")), reference.get((task, "planner"))
        if greedy and r_rand is not None and r_plan is not None:
            scores = [(g - r_rand) / (r_plan - r_rand) for g in greedy]
            row["normalized_score_mean"], row["normalized_score_std"] = _mean_std(scores)
        row["auc_train_return_mean"], row["auc_train_return_std"] = _mean_std(auc)
        row["gradient_steps_mean"] = statistics.mean(float(r["gradient_steps"]) for r in finals)
        row["wall_seconds_mean"] = statistics.mean(float(r["wall_seconds"]) for r in finals)
        row["device"] = "; ".join(sorted({s["config"].get("hardware", "?") for s in seeds_done}))
        row["commit"] = "; ".join(sorted({s["config"].get("commit", "?") for s in seeds_done}))
        table.append({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()})
    return table


def plot_task(task: str, found, reference: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, column, title in ((axes[0], "train_return_mean", "training episodes (exploring)"),
                              (axes[1], "greedy_return", "greedy evaluation")):
        for (t, algo), seeds in sorted(found.items()):
            if t != task:
                continue
            seeds = longest_runs(seeds)
            samples = np.array([float(r["samples"]) for r in seeds[0]["rows"]])
            values = np.array([[float(r[column]) if r[column] != "" else np.nan for r in s["rows"]]
                               for s in seeds])
            mean, std = values.mean(0), values.std(0)
            line, = ax.plot(samples, mean, marker="o", ms=3, label=f"{algo} ({len(seeds)} seeds)")
            ax.fill_between(samples, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        for policy, style in (("random", ":"), ("planner", "--")):
            if (task, policy) in reference:
                ax.axhline(reference[(task, policy)], color="k", ls=style, lw=1, label=policy)
        ax.set_title(title)
        ax.set_xlabel("samples")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("return per episode")
    axes[1].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{task}: mean ± std over seeds")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def build(cfg: LeaderboardConfig) -> list[dict]:
    found = collect(cfg)
    reference = load_reference(cfg.reference)
    table = summarize(found, reference)
    out = cfg.runs / "leaderboard.csv"
    atomic_write_csv(out, table, FIELDS)
    print(f"wrote {out} ({len(table)} rows)")
    for row in table:
        score = row.get("normalized_score_mean")
        print(f"  {row['task']:<18} {row['algo']:<10} seeds {row['seeds']}  greedy "
              f"{row.get('final_greedy_return_mean', float('nan')):8.3f} ± {row.get('final_greedy_return_std', 0):.3f}"
              + (f"  normalized {score:.3f}" if score is not None else ""))
    if cfg.plots:
        for task in sorted({t for t, _ in found}):
            path = cfg.runs / "plots" / f"{task}.png"
            plot_task(task, found, reference, path)
            print(f"wrote {path}")
    return table


def main() -> None:
    build(tyro.cli(LeaderboardConfig))


if __name__ == "__main__":
    main()
