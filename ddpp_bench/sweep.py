"""Run a grid of (task, algo, seed) training runs in parallel worker processes.

``python -m ddpp_bench.sweep --tasks PlanarReach6-v0 PlanarReach15-v0 --algos ddpp dqn --seeds 0-4``

Finished runs (metrics.csv holds every iteration) are skipped, partial ones resumed from their
checkpoint. Each worker is a spawn-context process with one torch thread (rendering on
lavapipe needs the other cores). A failed run is reported at the end; the others go on.
"""

from __future__ import annotations

import multiprocessing as mp
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import tyro

from ddpp_bench.agents import AGENTS, DDPPConfig, DQNConfig, MDQNConfig
from ddpp_bench.envs import check_task
from ddpp_bench.run import RunConfig, finished_iterations, train


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,7' -> [0, 2, 7]; '100-101,5' -> [100, 101, 5]."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            seeds += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    except ValueError:
        raise ValueError(f"bad --seeds '{text}': use a range like 0-4 or a list like 0,2,7") from None
    if not seeds:
        raise ValueError(f"bad --seeds '{text}': no seeds")
    return seeds


@dataclass
class SweepConfig:
    tasks: list[str] = field(default_factory=lambda: ["PlanarReach6-v0", "PlanarReach15-v0"])
    algos: list[str] = field(default_factory=lambda: list(AGENTS))
    seeds: str = "0-4"
    """Seeds as a range '0-4' or a list '0,2,7'."""
    workers: int = 2
    """Parallel worker processes (one torch thread each)."""
    out_root: Path = Path("runs")
    iterations: int | None = None
    """Iterations per run; default: each task's paper value."""
    num_envs: int = 1
    """Envs per run collecting in parallel (see ddpp_bench.run)."""
    ddpp: DDPPConfig = field(default_factory=DDPPConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    mdqn: MDQNConfig = field(default_factory=MDQNConfig)

    def jobs(self) -> list[RunConfig]:
        for task in self.tasks:
            check_task(task)
        for algo in self.algos:
            if algo not in AGENTS:
                raise ValueError(f"unknown algo '{algo}'; valid: {', '.join(AGENTS)}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        return [RunConfig(task=t, algo=a, seed=s, iterations=self.iterations, num_envs=self.num_envs,
                          sim_backend="cpu" if self.workers > 1 else "auto", out_root=self.out_root,
                          resume=True, ddpp=self.ddpp, dqn=self.dqn, mdqn=self.mdqn)
                for t in self.tasks for a in self.algos for s in parse_seeds(self.seeds)]


def _run_job(cfg: RunConfig) -> tuple[str, str]:
    try:
        rows = train(cfg, progress=False)
        last = rows[-1]
        return str(cfg.run_dir), (f"done: greedy {last['greedy_return']}, train {last['train_return_mean']}, "
                                  f"{last['gradient_steps']} grad steps, {last['wall_seconds']} s")
    except BaseException as err:  # report and go on with the other runs
        detail = str(err) if isinstance(err, SystemExit) else traceback.format_exc(limit=3)
        return str(cfg.run_dir), f"FAILED: {detail}"


def sweep(cfg: SweepConfig) -> dict[str, str]:
    todo = [job for job in cfg.jobs() if finished_iterations(job.run_dir) < job.iterations]
    total = len(cfg.jobs())
    print(f"{total} runs in the grid, {total - len(todo)} finished, {len(todo)} to run on {cfg.workers} workers")
    results: dict[str, str] = {}
    start = time.perf_counter()
    with mp.get_context("spawn").Pool(cfg.workers, maxtasksperchild=1) as pool:
        for run_dir, status in pool.imap_unordered(_run_job, todo):
            results[run_dir] = status
            print(f"[{len(results)}/{len(todo)} {time.perf_counter() - start:.0f}s] {run_dir}: {status}", flush=True)
    failed = [d for d, st in results.items() if st.startswith("FAILED")]
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed: {', '.join(failed)}")
    return results


def main() -> None:
    sweep(tyro.cli(SweepConfig))


if __name__ == "__main__":
    main()
