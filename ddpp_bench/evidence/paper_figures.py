"""The paper's Figs. 5-6 redrawn from the published runs: total reward per iteration of DDPP, Duel
DDPP, DQN and Duel DQN, mean ± std over seeds, under the `paper` protocol, one figure per arm
length with the reward's two readings side by side (the distance, PlanarReach*-v1, and as
printed, PlanarReach*Printed-v1; docs/method.md).

``ddpp-bench results`` writes them: ``results/paper_figures.csv`` holds every plotted
point (the mean training return of an iteration's episodes, over the seeds), and
``results/plots/figs5_6_n<n>.png`` is drawn from those rows alone.
"""

from __future__ import annotations

import statistics
from pathlib import Path

from ddpp_bench.evidence.collect import collect
from ddpp_bench.evidence.stages import READING_STAGES, STAGES
from ddpp_bench.io import atomic_write_csv, read_csv
from ddpp_bench.reference_table import load_reference

# One figure per arm length: (runs folder under the root, task) per panel, left to right.
FIGURES = {n: tuple((f"final/{STAGES[name].folder}", STAGES[name].task) for name in stages)
           for n, stages in READING_STAGES.items()}
PANEL_TITLES = ("reward as a distance: −(|ΔX| + |ΔY|)", "reward as printed: −|ΔX| + |ΔY|")
FIGURE_AGENTS = ("ddpp", "duel_ddpp", "dqn", "duel_dqn")  # the paper's four, as its figures plot them
CURVES = "paper_figures.csv"
FIELDS = ["task", "algo", "iteration", "samples", "seeds", "train_return_mean", "train_return_std"]
REFERENCE_LINES = (("planner", "--"), ("never_move", "-."), ("random", ":"))


def figure_path(root: Path, n_links: int) -> Path:
    return root / "plots" / f"figs5_6_n{n_links}.png"


def curve_rows(root: Path) -> list[dict]:
    """Every point of the figures: per task, paper agent and iteration, the mean and std over the
    finished seeds of the iteration's mean training return. Panels whose runs are not all there
    yet are left out, agent by agent."""
    rows = []
    for panels in FIGURES.values():
        for folder, task in panels:
            if not (root / folder / task).is_dir():
                continue
            found, _ = collect(root / folder, tasks=[task], algos=[a for a in FIGURE_AGENTS
                                                                if (root / folder / task / a).is_dir()])
            for algo in FIGURE_AGENTS:
                seeds = found.get((task, algo), [])
                for i, points in enumerate(zip(*(s["rows"] for s in seeds)), start=1):
                    returns = [float(r["train_return_mean"]) for r in points]
                    rows.append(dict(task=task, algo=algo, iteration=i, samples=int(points[0]["samples"]),
                                     seeds=len(returns), train_return_mean=round(statistics.mean(returns), 6),
                                     train_return_std=round(statistics.pstdev(returns), 6)))
    return rows


def plot_figures(root: Path, rows: list[dict]) -> list[Path]:
    """Each arm length's figure that has a curve, drawn from ``rows`` (curve_rows) and the
    reference returns."""
    import matplotlib.pyplot as plt

    from ddpp_bench.evidence.report import save_figure

    reference = load_reference()
    written = []
    for n_links, panels in FIGURES.items():
        if not any(r["task"] == task for _, task in panels for r in rows):
            continue
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
        for ax, (_, task), title in zip(axes, panels, PANEL_TITLES):
            for algo in FIGURE_AGENTS:
                curve = [r for r in rows if r["task"] == task and r["algo"] == algo]
                if not curve:
                    continue
                samples = [r["samples"] for r in curve]
                mean = [r["train_return_mean"] for r in curve]
                std = [r["train_return_std"] for r in curve]
                color = f"C{FIGURE_AGENTS.index(algo)}"  # one colour per agent in every panel
                ax.plot(samples, mean, marker="o", ms=3, color=color, label=f"{algo} ({curve[0]['seeds']} seeds)")
                ax.fill_between(samples, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)],
                                color=color, alpha=0.15)
            for policy, style in REFERENCE_LINES:
                if (task, policy) in reference:
                    ax.axhline(reference[(task, policy)], color="k", ls=style, lw=1, label=policy)
            ax.set_title(f"{task}: {title}", fontsize=9)
            ax.set_xlabel("samples")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="best")
        axes[0].set_ylabel("total reward per episode (training)")
        fig.suptitle(f"Figs. 5-6 redrawn, n = {n_links}: mean ± std over seeds, `paper` protocol")
        fig.tight_layout()
        written.append(save_figure(fig, figure_path(root, n_links)))
    return written


def write(root: Path, plots: bool = True) -> list[Path]:
    """The curves' CSV and, with ``plots``, the figures drawn from it."""
    rows = curve_rows(root)
    atomic_write_csv(root / CURVES, rows, FIELDS)
    return [root / CURVES] + (plot_figures(root, read_curves(root)) if plots else [])


def read_curves(root: Path) -> list[dict]:
    """The committed curves as typed rows."""
    return [dict(r, iteration=int(r["iteration"]), samples=int(r["samples"]), seeds=int(r["seeds"]),
                 train_return_mean=float(r["train_return_mean"]), train_return_std=float(r["train_return_std"]))
            for r in read_csv(root / CURVES)]
