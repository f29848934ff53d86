"""The reported experiments as data: the stages behind results/final/, and the sweeps they are.

``python -m ddpp_bench.experiments``                               every reported stage (resumable)
``python -m ddpp_bench.experiments --stages reach6_paper cloth --algos dqn``   some of them
``python -m ddpp_bench.experiments --stages explore_reach6 --dry-run``         what would train

A stage is a task under a protocol, its seeds, its runs folder results/final/<folder>/, its
algorithms, and where their settings come from: the best trial of each algorithm's study
(``tune.best_agent_config`` of results/tuning/, docs/tuning.md), or the config defaults (the
cloth, which has no study of its own). A tuned stage is one sweep per algorithm (their
settings differ); a stage at the defaults is one sweep of all its algorithms, which keeps every
worker busy to the end. Rerunning skips finished runs and resumes partial ones. Refused, naming
the study, before anything trains: a tuned stage whose study is missing or unfinished.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro

from ddpp_bench.agents import AlgoName, config_type
from ddpp_bench.agents.configs import changed_fields
from ddpp_bench.config import CONFIG_FIELDS, ProtocolName
from ddpp_bench.sweep import SweepConfig, sweep
from ddpp_bench.tune import TuneConfig, best_agent_config

TUNING_ROOT = Path("results/tuning")
FINAL_ROOT = Path("results/final")
TUNED_ON = "PlanarReach6-v1"  # every study's task; PlanarReach15-v1 is the held-out task
PAPER_AGENTS = ("duel_ddpp", "ddpp", "dqn", "duel_dqn", "mdqn", "drq")  # the paper's four, M-DQN, DrQ(ε)
EXPLORERS = ("bootstrapped_ddpp", "bootstrapped_dqn", "bootstrapped_ddpp_rnd", "bootstrapped_dqn_rnd")


@dataclass(frozen=True)
class Stage:
    task: str
    protocol: ProtocolName
    seeds: str
    folder: str
    """The runs folder under results/final/ (one per protocol or cloth rule)."""
    algos: tuple[str, ...]
    tuned_under: ProtocolName | None
    """The protocol of the studies whose best settings the algorithms run with; None: the config
    defaults."""


StageName = Literal["reach6_demos", "reach6_paper", "cloth", "reach15_demos", "reach15_paper", "cloth_transfer",
                    "reach6_demos_in_budget", "reach6_printed", "reach15_printed",
                    "explore_reach6", "explore_reach15", "explore_cloth", "explore_reach6_demos"]
STAGES: dict[str, Stage] = {
    # the paper's agents with the settings tuned under planner_demos (docs/tuning.md), under each protocol;
    # Duel DDPP + augmentation answers its question on one stage
    "reach6_demos": Stage("PlanarReach6-v1", "planner_demos", "0-9", "planner_demos", PAPER_AGENTS + ("duel_ddpp_aug",),
                          "planner_demos"),
    "reach6_paper": Stage("PlanarReach6-v1", "paper", "0-9", "paper", PAPER_AGENTS, "planner_demos"),
    # the cloth under two rules: every algorithm at its defaults, and with its reaching settings
    "cloth": Stage("FlipCloth-v0", "paper", "0-4", "paper", PAPER_AGENTS, None),
    "reach15_demos": Stage("PlanarReach15-v1", "planner_demos", "0-9", "planner_demos", PAPER_AGENTS, "planner_demos"),
    "reach15_paper": Stage("PlanarReach15-v1", "paper", "0-9", "paper", PAPER_AGENTS, "planner_demos"),
    "cloth_transfer": Stage("FlipCloth-v0", "paper", "0-4", "cloth_transfer", PAPER_AGENTS, "planner_demos"),
    # planner_demos at an equal number of transitions: the demonstrations take the place of own samples
    "reach6_demos_in_budget": Stage("PlanarReach6-v1", "planner_demos_in_budget", "0-9", "planner_demos_in_budget",
                                    PAPER_AGENTS, "planner_demos"),
    # the paper's experiment under its reward as printed (the PlanarReach*Printed-v1 tasks), at the
    # settings tuned under the other reading: no study of its own
    "reach6_printed": Stage("PlanarReach6Printed-v1", "paper", "0-9", "printed_reward", PAPER_AGENTS, "planner_demos"),
    "reach15_printed": Stage("PlanarReach15Printed-v1", "paper", "0-9", "printed_reward", PAPER_AGENTS,
                             "planner_demos"),
    # deep exploration (beyond the paper), tuned under the paper's protocol, the one it is for
    "explore_reach6": Stage("PlanarReach6-v1", "paper", "0-9", "paper", EXPLORERS, "paper"),
    "explore_reach15": Stage("PlanarReach15-v1", "paper", "0-9", "paper", EXPLORERS, "paper"),
    "explore_cloth": Stage("FlipCloth-v0", "paper", "0-4", "paper", EXPLORERS, None),
    "explore_reach6_demos": Stage("PlanarReach6-v1", "planner_demos", "0-9", "planner_demos", EXPLORERS, "paper"),
}
# The paper's reaching experiment on each arm under each reading of its reward (docs/method.md
# §5.1): (as a distance, as printed), the columns of the README's claims and of Figs. 5-6 redrawn.
READING_STAGES = {6: ("reach6_paper", "reach6_printed"), 15: ("reach15_paper", "reach15_printed")}
REPORTED = ("reach6_demos", "reach6_paper", "cloth", "reach15_demos", "reach15_paper", "cloth_transfer")


@dataclass
class ExperimentsConfig:
    stages: list[StageName] = field(default_factory=lambda: list(REPORTED))
    """Stages to train, in this order (default: the reported ones; the exploration stages once
    their studies have finished)."""
    algos: list[AlgoName] | None = None
    """Only these algorithms, in every stage that has them (default: each stage's own)."""
    workers: int = 2
    """Parallel runs of every sweep."""
    tuning_root: Path = TUNING_ROOT
    """Where the studies are."""
    out_root: Path = FINAL_ROOT
    """Where the stages' runs folders are."""
    dry_run: bool = False
    """Print each sweep's task, protocol, folder, algorithms and settings; train nothing."""


def stage_sweeps(stage: Stage, cfg: ExperimentsConfig) -> list[SweepConfig]:
    """The sweeps that train ``stage``: one per algorithm with its study's best settings, or one
    of all its algorithms at their defaults."""
    algos = [a for a in stage.algos if cfg.algos is None or a in cfg.algos]
    if not algos:
        return []
    common = dict(tasks=[stage.task], seeds=stage.seeds, workers=cfg.workers, protocol=stage.protocol,
                  out_root=cfg.out_root / stage.folder)
    if stage.tuned_under is None:
        return [SweepConfig(algos=algos, **common)]
    return [SweepConfig(algos=[algo], **common,
                        **{CONFIG_FIELDS[config_type(algo)]: tuned(algo, stage.tuned_under, cfg.tuning_root)})
            for algo in algos]


@functools.cache
def tuned(algo: str, protocol: str, tuning_root: Path):
    """The best settings of ``algo``'s study under ``protocol`` (read once per process)."""
    return best_agent_config(TuneConfig(task=TUNED_ON, algo=algo, protocol=protocol, out_root=tuning_root))


def plan(cfg: ExperimentsConfig) -> list[SweepConfig]:
    """Every sweep of the chosen stages, built (and so every study read) before anything trains."""
    return [s for name in cfg.stages for s in stage_sweeps(STAGES[name], cfg)]


def describe(sweep_cfg: SweepConfig) -> str:
    group = CONFIG_FIELDS[config_type(sweep_cfg.algos[0])]
    changed = changed_fields(getattr(sweep_cfg, group))
    return (f"{sweep_cfg.tasks[0]} {sweep_cfg.protocol} seeds {sweep_cfg.seeds} -> {sweep_cfg.out_root}: "
            f"{' '.join(sweep_cfg.algos)}" + (f" with {changed}" if len(sweep_cfg.algos) == 1 and changed else ""))


def main() -> None:
    cfg = tyro.cli(ExperimentsConfig)
    sweeps = plan(cfg)
    for sweep_cfg in sweeps:
        print(describe(sweep_cfg), flush=True)
        if not cfg.dry_run:
            sweep(sweep_cfg)


if __name__ == "__main__":
    main()
