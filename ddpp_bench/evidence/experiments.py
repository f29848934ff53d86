"""The reported experiments (the stages of ``evidence.stages``) as the sweeps that train them.

``ddpp-bench experiments``                               every reported stage (resumable)
``ddpp-bench experiments --stages reach6_paper cloth --algos dqn``   some of them
``ddpp-bench experiments --stages explore_reach6 --dry-run``         what would train

A stage's algorithms take their settings from the best trial of each algorithm's study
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

import tyro

from ddpp_bench.agents import AlgoName, config_type
from ddpp_bench.agents.configs import changed_fields
from ddpp_bench.config import CONFIG_FIELDS
from ddpp_bench.evidence.stages import FINAL_ROOT, REPORTED, STAGES, TUNED_ON, TUNING_ROOT, Stage, StageName
from ddpp_bench.sweep import SweepConfig, sweep
from ddpp_bench.tune import TuneConfig, best_agent_config
from ddpp_bench.cli import check_counts, check_values, command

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

    def __post_init__(self):
        check_values(self, "stages", "algos")
        check_counts(self, "workers")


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


@command
def main() -> None:
    cfg = tyro.cli(ExperimentsConfig)
    sweeps = plan(cfg)
    for sweep_cfg in sweeps:
        print(describe(sweep_cfg), flush=True)
        if not cfg.dry_run:
            sweep(sweep_cfg)


if __name__ == "__main__":
    main()
