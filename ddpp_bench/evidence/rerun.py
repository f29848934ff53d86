"""Train published runs again from their recorded settings, with this checkout's code.

``ddpp-bench rerun results/final/paper/PlanarReach6-v1/ddpp/seed_2 ... --out-root runs/rerun``

Each run folder's ``config.json`` gives the run's settings; the run is trained again (or
resumed: rerunning the command continues where it stopped) into
``<out-root>/<task>/<algo>/seed_<k>/``, one run after another. Once a rerun has finished, it
is compared with the original: the metrics either match value for value (``wall_seconds``
aside), or the first differing iteration and column are named. This is how a run trained from
code that was never committed is replaced by one that names its commit, and how a reader checks
that a published run reproduces.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import tyro

from ddpp_bench.training import train
from ddpp_bench.run_record import checked_run, load_run_config
from ddpp_bench.cli import command

UNCOMPARED = {"wall_seconds"}  # the only column a machine's speed changes


@dataclass
class RerunConfig:
    runs: tyro.conf.Positional[tuple[Path, ...]]
    """Run folders (each holds a config.json) to train again."""
    out_root: Path = Path("runs/rerun")
    """Where the reruns go, as <out-root>/<task>/<algo>/seed_<k>/."""
    allow_dirty: bool = False
    """Allow reruns into results/ from uncommitted code (their record says dirty)."""
    eval_episodes: int | None = None
    """Evaluate with this many greedy episodes per iteration instead of the recorded count (the
    cloth's runs made with 3, before 10 became its default). Training is the same either way:
    evaluation episodes have seeds of their own and greedy acting draws no random numbers."""

    def __post_init__(self):
        if not self.runs:
            raise ValueError("name at least one run folder to rerun")
        if self.eval_episodes is not None and self.eval_episodes < 0:
            raise ValueError(f"eval_episodes must be >= 0, got {self.eval_episodes}")


def first_difference(original: Path, rerun: Path) -> str | None:
    """Where two runs' metrics.csv first differ (None when every compared value is equal)."""
    a, b = checked_run(original).rows, checked_run(rerun).rows
    if len(a) != len(b):
        return f"{len(a)} iterations in the original, {len(b)} in the rerun"
    for i, (ra, rb) in enumerate(zip(a, b), start=1):
        for key in sorted((ra.keys() | rb.keys()) - UNCOMPARED):
            if ra.get(key) != rb.get(key):
                return f"iteration {i}, {key}: {ra.get(key)} in the original, {rb.get(key)} in the rerun"
    return None


def rerun(cfg: RerunConfig) -> list[tuple[Path, str | None]]:
    """Train every run again; returns (rerun folder, first difference or None) per run."""
    # every original is checked before any training: its record, and metrics to compare with
    recorded = [load_run_config(checked_run(run).dir) for run in cfg.runs]
    out = []
    for original, run_cfg in zip(cfg.runs, recorded):
        again = dataclasses.replace(run_cfg, out_root=cfg.out_root, resume=True, video=False,
                                    allow_dirty=cfg.allow_dirty,
                                    eval_episodes=run_cfg.eval_episodes if cfg.eval_episodes is None
                                    else cfg.eval_episodes)
        if again.run_dir.resolve() == Path(original).resolve():
            raise SystemExit(f"{original}: the rerun would train into the original's folder; choose another --out-root")
        train(again)
        diff = first_difference(Path(original), again.run_dir)
        print(f"{original} -> {again.run_dir}: " + ("metrics identical (wall_seconds aside)" if diff is None
                                                     else f"differs at {diff}"))
        out.append((again.run_dir, diff))
    return out


@command
def main() -> None:
    rerun(tyro.cli(RerunConfig))


if __name__ == "__main__":
    main()
