"""Data collection per iteration: sequential episodes against parallel envs.

``python -m ddpp_bench.bench collect --task PlanarReach6-v0 --num-envs 5``

Times one iteration's collection (M = 5 episodes of T = 30 steps, the agent acting with
exploration, no updates) with one env played M times, and with ``num_envs`` envs in parallel
(CPU: spawn-context worker processes; GPU: one batched ManiSkill process). Median over repeats;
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
          "sequential_s_median", "parallel_envs", "parallel_s_median", "speedup", "commit"]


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
    repeats: int = 3
    sim_backend: str = "auto"
    out_dir: Path = Path("runs/bench")


def _time_iteration(env, agent, cfg: CollectBenchConfig) -> list[float]:
    times = []
    for rep in range(cfg.repeats + 1):  # the first repeat warms up (worker start, caches)
        start = time.perf_counter()
        for k in range(cfg.episodes // env.num_envs):
            run_episodes(env, agent, rep * cfg.episodes + k * env.num_envs, cfg.steps_per_episode, explore=False)
        if rep:
            times.append(time.perf_counter() - start)
    return times


def main(cfg: CollectBenchConfig) -> dict:
    check_task(cfg.task)
    if cfg.episodes % cfg.num_envs:
        raise ValueError(f"num_envs={cfg.num_envs} must divide episodes={cfg.episodes}")
    torch.set_num_threads(1)
    backend = resolve_backend(cfg.sim_backend)
    medians = {}
    for n in (1, cfg.num_envs):
        env = make_env(cfg.task, num_envs=n, sim_backend=backend)
        try:
            device = "cuda" if backend == "gpu" else "cpu"
            agent = make_agent(cfg.algo, env.obs_shape, env.num_actions, None, device, 0)
            medians[n] = statistics.median(_time_iteration(env, agent, cfg))
        finally:
            env.close()
    row = dict(task=cfg.task, algo=cfg.algo, sim_backend=backend, device=device_name(device),
               episodes=cfg.episodes, steps_per_episode=cfg.steps_per_episode, repeats=cfg.repeats,
               sequential_s_median=round(medians[1], 3), parallel_envs=cfg.num_envs,
               parallel_s_median=round(medians[cfg.num_envs], 3),
               speedup=round(medians[1] / medians[cfg.num_envs], 2), commit=git_commit())
    out = cfg.out_dir / f"collect_{cfg.task}_{'gpu' if backend == 'gpu' else 'cpu'}.csv"
    atomic_write_csv(out, [row], FIELDS)
    print(f"{cfg.task} collection of {cfg.episodes}x{cfg.steps_per_episode} steps: sequential "
          f"{medians[1]:.2f} s, {cfg.num_envs} parallel envs {medians[cfg.num_envs]:.2f} s, "
          f"speed-up {row['speedup']}x; wrote {out}")
    return row
