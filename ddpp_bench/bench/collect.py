"""Data collection per iteration: sequential episodes against parallel envs.

``python -m ddpp_bench.bench collect --task PlanarReach6-v1 --num-envs 5``

Times one iteration's collection (M = 5 episodes of T = 30 steps, the agent acting greedily:
the same forward pass as exploring, no updates) with one env played M times, and with
``num_envs`` envs in parallel (CPU: a share in this process plus worker processes, see
``ddpp_bench.envs``; GPU: one batched ManiSkill process). The variants alternate, and each
speed-up is the median of the per-repeat ratios; writes
``results/bench/collect_<task>_<device>.csv``, a row per parallel variant
(``--num-workers 0 1 2 4`` compares worker counts on CPU; workers = 0 on the GPU).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from ddpp_bench.agents import AlgoName, make_agent
from ddpp_bench.envs import make_env
from ddpp_bench.io import atomic_write_csv, check_replaceable, git_commit
from ddpp_bench.machine import device_name
from ddpp_bench.rollout import run_episodes
from ddpp_bench.task_env import SimBackend, resolve_backend
from ddpp_bench.tasks import TaskId, task_class
from ddpp_bench.cli import check_counts

FIELDS = ["task", "algo", "sim_backend", "device", "episodes", "steps_per_episode", "repeats",
          "sequential_s_median", "parallel_envs", "workers", "parallel_s_median", "speedup", "commit"]
KEY = ("task", "algo", "sim_backend", "parallel_envs")  # what a row measures: a rerun replaces only these


@dataclass
class CollectBenchConfig:
    task: TaskId = "PlanarReach6-v1"
    algo: AlgoName = "duel_ddpp"
    """Agent whose policy acts (its act() cost is part of collection)."""
    episodes: int = 5
    """M, episodes per iteration."""
    steps_per_episode: int = 30
    num_envs: int = 5
    """Parallel envs; must divide the episodes."""
    num_workers: list[int] | None = None
    """CPU only: worker processes to compare (one row each, e.g. 0 1 2 4); default: make_env's
    (one per core besides the main process's)."""
    repeats: int = 15
    sim_backend: SimBackend = "auto"
    out_dir: Path = Path("runs/bench")

    def __post_init__(self) -> None:
        check_counts(self, "episodes", "steps_per_episode", "num_envs", "repeats")
        if any(workers < 0 for workers in self.num_workers or []):  # 0: every env in this process
            raise ValueError(f"CollectBenchConfig.num_workers={self.num_workers}: must be >= 0")
        if self.episodes % self.num_envs:
            raise ValueError(f"num_envs={self.num_envs} must divide episodes={self.episodes}")


def _time_iteration(env, agent, cfg: CollectBenchConfig, rep: int) -> float:
    start = time.perf_counter()
    for k in range(cfg.episodes // env.num_envs):
        first = rep * cfg.episodes + k * env.num_envs
        run_episodes(env, [agent], list(range(first, first + env.num_envs)), cfg.steps_per_episode, explore=False)
    return time.perf_counter() - start


def main(cfg: CollectBenchConfig) -> list[dict]:
    task_class(cfg.task)  # raises on an unknown task
    torch.set_num_threads(1)
    backend = resolve_backend(cfg.sim_backend, cfg.num_envs)
    if backend == "gpu" and cfg.num_workers:
        raise ValueError("num_workers applies to the CPU backend only")
    out = cfg.out_dir / f"collect_{cfg.task}_{'gpu' if backend == 'gpu' else 'cpu'}.csv"
    check_replaceable(out, [dict(task=cfg.task, algo=cfg.algo, sim_backend=backend, parallel_envs=cfg.num_envs)], KEY)
    device = "cuda" if backend == "gpu" else "cpu"
    envs = {}  # variant label -> env; "sequential" is the baseline every other variant is timed against
    try:
        envs["sequential"] = make_env(cfg.task, num_envs=1, sim_backend=backend)
        for workers in cfg.num_workers or [None]:
            env = make_env(cfg.task, num_envs=cfg.num_envs, sim_backend=backend, num_workers=workers)
            envs[getattr(env, "num_workers", 0)] = env
        agent = make_agent(cfg.algo, envs["sequential"].obs_shape, envs["sequential"].num_actions, None, device, 0)
        # All variants alternate, so they see the same background load; the first round warms
        # up (caches, lazy allocations) and is dropped.
        times = {label: [] for label in envs}
        for rep in range(cfg.repeats + 1):
            for label, env in envs.items():
                t = _time_iteration(env, agent, cfg, rep)
                if rep:
                    times[label].append(t)
    finally:
        for env in envs.values():
            env.close()
    seq = times.pop("sequential")
    rows = []
    for workers, par in times.items():
        rows.append(dict(
            task=cfg.task, algo=cfg.algo, sim_backend=backend, device=device_name(device), episodes=cfg.episodes,
            steps_per_episode=cfg.steps_per_episode, repeats=cfg.repeats,
            sequential_s_median=round(statistics.median(seq), 3), parallel_envs=cfg.num_envs, workers=workers,
            parallel_s_median=round(statistics.median(par), 3),
            speedup=round(statistics.median(s / p for s, p in zip(seq, par)), 2), commit=git_commit()))
        print(f"{cfg.task} collection of {cfg.episodes}x{cfg.steps_per_episode} steps: sequential "
              f"{rows[-1]['sequential_s_median']:.3f} s, {cfg.num_envs} parallel envs with {workers} worker "
              f"processes {rows[-1]['parallel_s_median']:.3f} s, speed-up (median of per-repeat ratios) "
              f"{rows[-1]['speedup']}x")
    atomic_write_csv(out, rows, FIELDS)
    print(f"wrote {out}")
    return rows
