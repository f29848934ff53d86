"""Data collection per iteration: sequential episodes against parallel envs.

``python -m ddpp_bench.bench collect --task PlanarReach6-v0 --num-envs 5``

Times one iteration's collection (M = 5 episodes of T = 30 steps, the agent acting with
exploration, no updates) with one env played M times, and with ``num_envs`` envs in parallel
(CPU: spawn-context worker processes; GPU: one batched ManiSkill process). The two alternate,
and the speed-up is the median of the per-repeat ratios;
writes ``runs/bench/collect_<task>_<device>.csv`` with the speed-up.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from ddpp_bench.agents import make_agent
from ddpp_bench.envs import check_task, make_env, resolve_backend
from ddpp_bench.io import atomic_write_csv, device_name, git_commit
from ddpp_bench.run import run_episodes

FIELDS = ["task", "algo", "sim_backend", "device", "episodes", "steps_per_episode", "repeats",
          "sequential_s_median", "parallel_envs", "workers", "parallel_s_median", "speedup", "commit"]


@dataclass
class CollectBenchConfig:
    task: str = "PlanarReach6-v0"
    algo: str = "duel_ddpp"
    """Agent whose policy acts (its act() cost is part of collection)."""
    episodes: int = 5
    """M, episodes per iteration."""
    steps_per_episode: int = 30
    num_envs: int = 5
    """Parallel envs; must divide the episodes."""
    num_workers: int | None = None
    """CPU worker processes holding the parallel envs (default: one per core)."""
    repeats: int = 3
    sim_backend: str = "auto"
    out_dir: Path = Path("runs/bench")


def _time_iteration(env, agent, cfg: CollectBenchConfig, rep: int) -> float:
    start = time.perf_counter()
    for k in range(cfg.episodes // env.num_envs):
        first = rep * cfg.episodes + k * env.num_envs
        run_episodes(env, [agent], list(range(first, first + env.num_envs)), cfg.steps_per_episode, explore=False)
    return time.perf_counter() - start


def main(cfg: CollectBenchConfig) -> dict:
    check_task(cfg.task)
    if cfg.episodes % cfg.num_envs:
        raise ValueError(f"num_envs={cfg.num_envs} must divide episodes={cfg.episodes}")
    torch.set_num_threads(1)
    backend = resolve_backend(cfg.sim_backend)
    device = "cuda" if backend == "gpu" else "cpu"
    envs = {}
    try:
        for n in (1, cfg.num_envs):
            envs[n] = make_env(cfg.task, num_envs=n, sim_backend=backend, num_workers=cfg.num_workers if n > 1 else None)
        agent = make_agent(cfg.algo, envs[1].obs_shape, envs[1].num_actions, None, device, 0)
        # Sequential and parallel alternate, so both see the same background load; the first
        # round warms up (caches, lazy allocations) and is dropped.
        times = {n: [] for n in envs}
        for rep in range(cfg.repeats + 1):
            for n, env in envs.items():
                t = _time_iteration(env, agent, cfg, rep)
                if rep:
                    times[n].append(t)
    finally:
        for env in envs.values():
            env.close()
    seq, par = times[1], times[cfg.num_envs]
    workers = getattr(envs[cfg.num_envs], "num_workers", 1)
    row = dict(task=cfg.task, algo=cfg.algo, sim_backend=backend, device=device_name(device),
               episodes=cfg.episodes, steps_per_episode=cfg.steps_per_episode, repeats=cfg.repeats,
               sequential_s_median=round(statistics.median(seq), 3), parallel_envs=cfg.num_envs,
               workers=workers, parallel_s_median=round(statistics.median(par), 3),
               speedup=round(statistics.median(s / p for s, p in zip(seq, par)), 2), commit=git_commit())
    out = cfg.out_dir / f"collect_{cfg.task}_{'gpu' if backend == 'gpu' else 'cpu'}.csv"
    atomic_write_csv(out, [row], FIELDS)
    print(f"{cfg.task} collection of {cfg.episodes}x{cfg.steps_per_episode} steps: sequential "
          f"{row['sequential_s_median']:.3f} s, {cfg.num_envs} parallel envs in {workers} processes "
          f"{row['parallel_s_median']:.3f} s, speed-up (median of per-repeat ratios) {row['speedup']}x; wrote {out}")
    return row
