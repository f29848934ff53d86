"""Environment throughput: env.step per second with the camera on, against a ManiSkill anchor.

``python -m ddpp_bench.bench env --task PlanarReach6-v1 [--num-envs 1 16 64]`` measures the
task through ``make_env`` (the agent-facing path: render + image conversion included) and, in
the same run, ManiSkill's own anchor task (``PushCube-v1`` on CPU, ``PickCube-v1`` on GPU, both
with an RGB camera at the task's 84x84) with random actions. Reports medians over repeats and
the ratio task/anchor; writes ``results/bench/env_<task>_<device>.csv``. Timings on a shared CPU
are noisy: compare the ratio, not the absolute numbers.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import torch

from ddpp_bench.envs import make_env
from ddpp_bench.task_env import SimBackend, render_backend, resolve_backend
from ddpp_bench.tasks import TaskId, task_class
from ddpp_bench.io import atomic_write_csv, check_replaceable, git_commit
from ddpp_bench.machine import device_name
from ddpp_bench.cli import check_counts, check_values

FIELDS = ["task", "num_envs", "sim_backend", "device", "repeats", "steps_per_repeat",
          "median_steps_per_s", "min_steps_per_s", "max_steps_per_s", "median_steps_per_cpu_s", "median_ms_per_step",
          "anchor_task", "anchor_median_steps_per_s", "ratio_to_anchor", "gpu_mem_mb", "commit"]
KEY = ("task", "num_envs", "sim_backend")  # what a row measures: a rerun replaces only these


@dataclass
class EnvBenchConfig:
    task: TaskId = "PlanarReach6-v1"
    """ddpp-bench task to measure."""
    num_envs: list[int] = field(default_factory=lambda: [1])
    """Env counts to measure (several CPU envs run in worker processes; GPU envs in one process)."""
    sim_backend: SimBackend = "auto"
    repeats: int = 5
    """Timed repeats per setting; the median is reported."""
    steps: int = 200
    """env.step calls per repeat (after a warm-up of steps // 10)."""
    anchor: str | None = None
    """ManiSkill anchor task (default: PushCube-v1 on CPU, PickCube-v1 on GPU; 'none' to skip)."""
    seed: int = 0
    out_dir: Path = Path("runs/bench")

    def __post_init__(self) -> None:
        check_values(self, "num_envs")
        check_counts(self, "num_envs", "repeats", "steps")
        if self.anchor not in (None, "none") and self.anchor not in gym.registry:
            raise ValueError(f"--anchor {self.anchor!r} is no registered ManiSkill task (e.g. PushCube-v1), or 'none'")


def _time_steps(step_fn, steps: int, repeats: int, sync) -> tuple[list[float], list[float]]:
    """Steps per wall-clock second and per CPU second of this process, one of each per repeat.
    The CPU rate is what one core gives when other jobs share the machine (it excludes the
    time spent waiting for the core; CPU vector envs' worker processes are not counted)."""
    for _ in range(max(1, steps // 10)):
        step_fn()
    rates, cpu_rates = [], []
    for _ in range(repeats):
        sync()
        start, cpu_start = time.perf_counter(), time.process_time()
        for _ in range(steps):
            step_fn()
        sync()
        rates.append(steps / (time.perf_counter() - start))
        cpu_rates.append(steps / (time.process_time() - cpu_start))
    return rates, cpu_rates


def _bench_task(cfg: EnvBenchConfig, num_envs: int, backend: str, sync) -> tuple[list[float], list[float]]:
    env = make_env(cfg.task, num_envs=num_envs, seed=cfg.seed, sim_backend=backend)
    env.reset()
    generator = torch.Generator().manual_seed(cfg.seed)
    state = {"t": 0}

    def step():
        env.step(torch.randint(env.num_actions, (num_envs,), generator=generator))
        state["t"] += 1
        if state["t"] % 30 == 0:  # the paper's episode length
            env.reset()

    try:
        rates, cpu_rates = _time_steps(step, cfg.steps, cfg.repeats, sync)
        return [r * num_envs for r in rates], [r * num_envs for r in cpu_rates]
    finally:
        env.close()


def _bench_anchor(anchor: str, num_envs: int, backend: str, cfg: EnvBenchConfig, sync) -> list[float]:
    import mani_skill.envs  # noqa: F401  (registers ManiSkill's own tasks)

    kwargs = dict(obs_mode="rgb", sim_backend=backend, render_backend=render_backend(backend, torch.cuda.is_available()),
                  sensor_configs=dict(width=84, height=84))
    if backend == "cpu" and num_envs > 1:
        from mani_skill.utils.wrappers import CPUGymWrapper

        env = gym.vector.AsyncVectorEnv(
            [lambda: CPUGymWrapper(gym.make(anchor, num_envs=1, **kwargs)) for _ in range(num_envs)],
            context="spawn")
    else:
        env = gym.make(anchor, num_envs=num_envs, **kwargs)
    env.reset(seed=cfg.seed)
    env.action_space.seed(cfg.seed)
    try:
        rates, _ = _time_steps(lambda: env.step(env.action_space.sample()), cfg.steps, cfg.repeats, sync)
        return [r * num_envs for r in rates]
    finally:
        env.close()


def main(cfg: EnvBenchConfig) -> list[dict]:
    task_class(cfg.task)  # raises on an unknown task
    torch.set_num_threads(1)
    backend = resolve_backend(cfg.sim_backend, max(cfg.num_envs))
    use_cuda = backend == "gpu" or (backend == "torch" and torch.cuda.is_available())
    sync = torch.cuda.synchronize if use_cuda else (lambda: None)
    # ManiSkill's anchors need a scene: the torch path is timed alone unless one is named
    anchor = cfg.anchor or ("none" if backend == "torch" else "PickCube-v1" if use_cuda else "PushCube-v1")
    out = cfg.out_dir / f"env_{cfg.task}_{backend}{'_cuda' if backend == 'torch' and use_cuda else ''}.csv"
    check_replaceable(out, [dict(task=cfg.task, num_envs=n, sim_backend=backend) for n in cfg.num_envs], KEY)
    rows = []
    for n in cfg.num_envs:
        if use_cuda:
            torch.cuda.reset_peak_memory_stats()
        rates, cpu_rates = _bench_task(cfg, n, backend, sync)
        gpu_mem = torch.cuda.max_memory_allocated() / 2**20 if use_cuda else 0.0
        anchor_rates = [] if anchor == "none" else _bench_anchor(anchor, n, backend, cfg, sync)
        median = statistics.median(rates)
        anchor_median = statistics.median(anchor_rates) if anchor_rates else float("nan")
        row = dict(
            task=cfg.task, num_envs=n, sim_backend=backend, device=device_name("cuda" if use_cuda else "cpu"),
            repeats=cfg.repeats, steps_per_repeat=cfg.steps, median_steps_per_s=round(median, 1),
            min_steps_per_s=round(min(rates), 1), max_steps_per_s=round(max(rates), 1),
            median_steps_per_cpu_s=round(statistics.median(cpu_rates), 1) if backend == "gpu" or n == 1 else "",
            median_ms_per_step=round(1000 * n / median, 3), anchor_task=anchor,
            anchor_median_steps_per_s=round(anchor_median, 1),
            ratio_to_anchor=round(median / anchor_median, 2) if anchor_rates else "",
            gpu_mem_mb=round(gpu_mem, 1), commit=git_commit())
        rows.append(row)
        print(f"{cfg.task} x{n} [{backend}]: {median:.0f} steps/s ({row['median_ms_per_step']} ms/step per env; "
              f"{row['median_steps_per_cpu_s'] or '-'} steps per CPU second); "
              f"{anchor}: {anchor_median:.0f} steps/s; ratio {row['ratio_to_anchor']}")
    atomic_write_csv(out, rows, FIELDS)
    print(f"wrote {out}")
    return rows
