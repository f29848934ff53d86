"""The leaderboard's Markdown tables and plots (the paper's learning curves, rliable's
performance profiles), from the rows and scores that ddpp_bench.evidence.leaderboard computes."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from rliable import library, plot_utils

from ddpp_bench.evidence import stats
from ddpp_bench.evidence.collect import CLAIM_SCORES
from ddpp_bench.io import check_output_file
from ddpp_bench.reference_table import REFERENCE_POLICIES
from ddpp_bench.run_record import short_machine


def _interval(row: dict, name: str, digits: int = 2) -> str:
    """"value [low, high]" of ``name`` (an IQM, or a probability of improvement) in a leaderboard
    or claims row, or "" where it is blank."""
    if row.get(name, "") == "":
        return ""
    low, high = (row[f"{name}_ci_low"], row[f"{name}_ci_high"]) if f"{name}_ci_low" in row else (
        row["ci_low"], row["ci_high"])
    return f"{row[name]:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]".replace("-", "−")


def _rank(row: dict) -> float:
    """Best first: by normalized IQM, by raw IQM where the task has no planner, unevaluated last."""
    for name in ("normalized_score_iqm", "final_greedy_return_iqm"):
        if row.get(name, "") != "":
            return -row[name]
    return float("inf")


def machines_text(made_on: list[dict]) -> str:
    """made_on.csv's rows of one (task, algo) as the tables name them: "8 EPYC AVX2 cca8636, 2 Xeon ba0c956"."""
    return ", ".join(f"{row['runs']} {short_machine(row['device'], row['isa'])} {row['commit']}" for row in made_on)


TABLE_HEADER = ("| algo | seeds | final greedy IQM [95% CI] | normalized IQM [CI] | normalized last-3 IQM [CI] "
                "| normalized greedy AUC IQM [CI] | normalized training AUC IQM [CI] | grad steps | wall s | made on |")


def check_own_markdown(path: Path) -> None:
    """Refuse (SystemExit naming the file) to replace a leaderboard.md that markdown_tables did
    not write (it holds none of its tables)."""
    check_output_file(path)
    try:
        ours = not path.exists() or TABLE_HEADER in path.read_text()
    except (OSError, UnicodeDecodeError):
        ours = False
    if not ours:
        raise SystemExit(f"{path} exists and is not a leaderboard's tables; write elsewhere (--out) or remove it")


def markdown_tables(table: list[dict], claims: list[dict], made_on: list[dict]) -> str:
    """Per task, the leaderboard's interval estimates (best normalized IQM first) and where the
    runs were made (made_on.csv's rows); then every claim with its probabilities of improvement,
    their verdicts, and the Holm-adjusted verdict after the slash."""
    lines = []
    for task in sorted({r["task"] for r in table}):
        rows = sorted((r for r in table if r["task"] == task), key=_rank)
        lines += [f"**{task}** ({rows[0]['protocol']}, {rows[0]['samples']} samples)", "", TABLE_HEADER,
                  "|---|---|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['algo']} | {r['seeds']} | {_interval(r, 'final_greedy_return_iqm')} "
                  f"| {_interval(r, 'normalized_score_iqm')} | {_interval(r, 'normalized_last3_iqm')} "
                  f"| {_interval(r, 'normalized_auc_iqm')} "
                  f"| {_interval(r, 'normalized_auc_train_iqm')} | {r['gradient_steps_mean']:.0f} "
                  f"| {r['wall_seconds_mean']:.0f} "
                  f"| {machines_text([m for m in made_on if (m['task'], m['algo']) == (task, r['algo'])])} |"
                  for r in rows]
        lines.append("")
    if claims:
        lines += ["| task | claim | source | seeds | " + " | ".join(f"P, {name} [CI]" for name in CLAIM_SCORES) + " |",
                  "|---|---|---|---|" + "---|" * len(CLAIM_SCORES)]
        grouped = defaultdict(dict)
        for c in claims:
            grouped[(c["task"], c["claim"], c["source"], f"{c['seeds_better']}+{c['seeds_worse']}")][c["score"]] = c
        for (task, claim, source, seeds), by_score in grouped.items():
            cells = [f"{_interval(c, 'probability_of_improvement')} {c['verdict']} / {c['verdict_holm']}"
                     if (c := by_score.get(name)) else "" for name in CLAIM_SCORES]
            lines.append(f"| {task} | {claim} | {source} | {seeds} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def check_own_figure(path: Path) -> None:
    """Refuse (SystemExit naming the file) to replace a file that is not a figure Matplotlib drew
    (its PNG names Matplotlib as its software, near the start)."""
    try:
        ours = not path.exists() or b"Matplotlib" in path.read_bytes()[:256]
    except OSError:
        ours = False
    if not ours:
        raise SystemExit(f"{path} exists and is not a figure this project drew; write elsewhere (--out) or remove it")


def save_figure(fig, path: Path) -> Path:
    check_own_figure(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def curves_figure(task: str, found, reference: dict):
    """The task's learning curves, training and greedy, mean ± std over each algorithm's seeds."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, column, title in ((axes[0], "train_return_mean", "training episodes (exploring)"),
                              (axes[1], "greedy_return", "greedy evaluation")):
        for (t, algo), seeds in sorted(found.items()):
            if t != task:
                continue
            samples = np.array([float(r["samples"]) for r in seeds[0]["rows"]])
            values = np.array([[float(r[column]) if r[column] != "" else np.nan for r in s["rows"]]
                               for s in seeds])
            mean, std = values.mean(0), values.std(0)
            line, = ax.plot(samples, mean, marker="o", ms=3, label=f"{algo} ({len(seeds)} seeds)")
            ax.fill_between(samples, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        for policy, style in zip(REFERENCE_POLICIES, (":", "-.", "--", (0, (3, 1, 1, 1)), (0, (1, 4))), strict=True):
            if (task, policy) in reference:
                ax.axhline(reference[(task, policy)], color="k", ls=style, lw=1, label=policy)
        ax.set_title(title)
        ax.set_xlabel("samples")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("return per episode")
    axes[1].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{task}: mean ± std over seeds")
    fig.tight_layout()
    return fig


def profile_figure(task: str, scores: dict[tuple[str, str], dict[str, np.ndarray]], reference: dict,
                   reps: int, seed: int):
    """rliable's performance profile of the final greedy return over every algorithm's seeds:
    the fraction of runs scoring above τ, with 95% bootstrap bands (None: no greedy scores)."""
    normalize = stats.normalizer(task, reference) or (lambda r: r)
    finals = {algo: normalize(s["final_greedy_return"])[:, None]
              for (t, algo), s in sorted(scores.items()) if t == task and len(s["final_greedy_return"])}
    if not finals:
        return None
    lines = {policy: normalize(reference[(task, policy)]) for policy in REFERENCE_POLICIES if (task, policy) in reference}
    values = np.concatenate([f.ravel() for f in finals.values()] + [np.array(list(lines.values()))])
    pad = 0.05 * (values.max() - values.min() or 1.0)
    taus = np.linspace(values.min() - pad, values.max() + pad, 201)
    with stats.seeded_bootstrap(seed):
        profiles, bands = library.create_performance_profile(
            finals, taus, reps=reps,
            custom_profile_func=lambda runs, tau: (runs.ravel()[:, None] > tau).mean(0))  # vectorized score distribution
    fig, ax = plt.subplots(figsize=(7, 4.2))
    plot_utils.plot_performance_profiles(
        profiles, taus, performance_profile_cis=bands, ax=ax, labelsize="medium", ticklabelsize="medium",
        xlabel="normalized final greedy return τ" if stats.normalizer(task, reference) else "final greedy return τ",
        ylabel="fraction of runs scoring > τ")
    for (policy, x), style in zip(lines.items(), (":", "-.", "--")):
        ax.axvline(x, color="k", ls=style, lw=1, label=policy)
    ax.legend(fontsize=8)
    ax.set_title(f"{task}: performance profile ({', '.join(f'{a} {len(f)}' for a, f in finals.items())} seeds)",
                 fontsize=9)
    fig.tight_layout()
    return fig
