"""The reported experiments as data: the stages behind results/final/, read by the commands that
train them (``evidence.experiments``) and by those that publish them, without optuna or torch.

A stage is a task under a protocol, its seeds, its runs folder results/final/<folder>/, its
algorithms, and where their settings come from: the best trial of each algorithm's study
(results/tuning/, docs/tuning.md), or the config defaults (the cloth, which has no study of its own).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ddpp_bench.config import ProtocolName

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
REPORTED = ("reach6_demos", "reach6_paper", "reach6_printed", "cloth", "reach15_demos", "reach15_paper",
            "reach15_printed", "cloth_transfer")
