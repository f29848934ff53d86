"""Run a grid of (task, algo, seed) training runs in parallel worker processes, or on a Ray cluster.

``python -m ddpp_bench.sweep --tasks PlanarReach6-v1 PlanarReach15-v1 --algos ddpp dqn --seeds 0-4``
``python -m ddpp_bench.sweep ... --backend ray [--ray-address HOST:PORT]`` (see ddpp_bench.ray_backend)

Finished runs (metrics.csv holds every iteration) are skipped, partial ones resumed from their
checkpoint. Each worker is a spawn-context process with one torch thread (rendering on
lavapipe needs the other cores). With ``--seeds-per-process S`` a worker trains S seeds of a
(task, algo) in lockstep, their episodes batched into one env (``run.train_seeds``; the way to
fill a GPU's batched simulation); each run's metrics are those it gets trained alone. A failed
job is reported at the end; the others go on. Both backends run the same job function
(``run_job``) and report alike.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Iterator, Literal

import tyro

from ddpp_bench.agents import REGISTRY, AlgoName
from ddpp_bench.config import (CONFIG_FIELDS, AgentConfigGroups, DemoConfig, ProtocolName, RayConfig, RunConfig,
                               Schedule, parse_seeds)
from ddpp_bench.run_record import available_cores, check_reportable, differing_settings, load_run_config, with_threads
from ddpp_bench.choices import AgentObs, TaskId
from ddpp_bench.cli import check_values
from ddpp_bench.cli import command


@dataclass
class SweepConfig(Schedule, AgentConfigGroups):
    tasks: list[TaskId] = field(default_factory=lambda: ["PlanarReach6-v1", "PlanarReach15-v1"])
    algos: list[AlgoName] = field(default_factory=lambda: list(REGISTRY))
    seeds: str = "0-4"
    """Seeds as a range '0-4' or a list '0,2,7'."""
    workers: int = 2
    """Parallel worker processes (the cores shared among them); with --backend ray and no
    --ray-address, the CPUs of the local Ray cluster the sweep starts."""
    out_root: Path = Path("runs")
    num_envs: int = 1
    """Envs per run collecting in parallel (see ddpp_bench.run)."""
    seeds_per_process: int = 1
    """Seeds of one (task, algo) trained in lockstep by one worker, in one env of
    seeds_per_process x num_envs envs (GPU: one ManiSkill batch). 1: one run per worker."""
    population: bool = False
    """The lockstep's seeds take their gradient steps as one batch (see ddpp_bench.run --population)."""
    protocol: ProtocolName = "paper"
    """The named condition of every run (ddpp_bench.config.PROTOCOLS); "custom": --agent-obs and --demos.*."""
    agent_obs: AgentObs = "pixels"
    """What agents observe (see ddpp_bench.run)."""
    demos: DemoConfig = field(default_factory=DemoConfig)
    """Planner demonstrations for every run (see ddpp_bench.run)."""
    backend: Literal["local", "ray"] = "local"
    """local: --workers processes on this machine; ray: each job a Ray task on a Ray cluster
    (needs the ray extra: pip install 'ddpp-bench[ray]')."""
    ray: Annotated[RayConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=RayConfig)
    allow_dirty: bool = False
    """Train into results/, the published archive, from a tree with uncommitted code (see ddpp_bench.run)."""

    def __post_init__(self) -> None:
        """Every setting checked before anything runs (tyro reports a ValueError in one line)."""
        super().__post_init__()
        check_values(self, "tasks", "algos")
        first_seed = parse_seeds(self.seeds)[0]
        for name in ("workers", "seeds_per_process", "num_envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for task in self.tasks:  # each (task, algo) makes a run, its seeds aside
            for algo in self.algos:
                self.run_config(task, algo, first_seed)
        if self.backend == "local" and self.ray != RayConfig():
            raise ValueError("the --ray-* options apply to --backend ray only")
        if self.ray.ray_max_retries < 0:
            raise ValueError(f"ray_max_retries must be >= 0, got {self.ray.ray_max_retries}")
        if self.ray.ray_gpus_per_run is not None and self.ray.ray_gpus_per_run < 0:
            raise ValueError(f"ray_gpus_per_run must be >= 0, got {self.ray.ray_gpus_per_run}")

    def jobs(self) -> list[RunConfig]:
        # The cores are shared among the workers (a Ray task has one CPU); a run started before
        # keeps its recorded thread count.
        processes = self.workers if self.backend == "local" else available_cores()
        return [with_threads(self.run_config(t, a, s), processes)
                for t in self.tasks for a in self.algos for s in parse_seeds(self.seeds)]

    def run_config(self, task: str, algo: str, seed: int) -> RunConfig:
        """One run of the grid (ValueError, naming the setting, where the sweep's settings do not
        make one)."""
        return RunConfig(task=task, algo=algo, seed=seed, num_envs=self.num_envs, **self.schedule(),
                         sim_backend="cpu" if self.workers > 1 and self.backend == "local" else "auto",
                         out_root=self.out_root, resume=True, protocol=self.protocol, agent_obs=self.agent_obs,
                         demos=self.demos, allow_dirty=self.allow_dirty, population=self.population,
                         **{group: getattr(self, group) for group in CONFIG_FIELDS.values()})

    def groups(self, runs: list[RunConfig]) -> list[list[RunConfig]]:
        """Runs of the same (task, algo) in chunks of seeds_per_process, trained together."""
        by_pair: dict[tuple[str, str], list[RunConfig]] = {}
        for run in runs:
            by_pair.setdefault((run.task, run.algo), []).append(run)
        n = self.seeds_per_process
        return [pair[i:i + n] for pair in by_pair.values() for i in range(0, len(pair), n)]


def _die_with_parent(parent: int) -> None:
    """Pool worker initializer: end this worker when the sweep that started it dies, even by
    SIGKILL (no orphan training the queue and then blocking on a pipe forever). Linux: the
    kernel's parent-death signal; elsewhere, a thread that watches the parent's pid."""
    if sys.platform.startswith("linux"):
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    else:
        def watch():
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, daemon=True).start()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the sweep's to answer (worker_pool)
    signal.signal(signal.SIGTERM, _stop_job)


def _stop_job(signum, frame) -> None:
    """A pool worker's SIGTERM (worker_pool's answer to Ctrl-C): its job stops as a Python
    exception, so that its run's files stay whole and the process's resources are released."""
    raise SystemExit("stopped: the sweep was interrupted")


@contextmanager
def worker_pool(workers: int) -> Iterator[ProcessPoolExecutor]:
    """Spawn-context worker processes for training runs, which die with this process.
    Non-daemonic (unlike multiprocessing.Pool's), so a run's CPU vector env can start its own
    worker processes (those end when their pipe to the pool worker closes). On Ctrl-C (which
    the workers ignore) their jobs are stopped where they are (SIGTERM, see _stop_job): each run
    keeps its last whole checkpoint, and leaving the pool would otherwise wait for them to end."""
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_die_with_parent,
                               initargs=(os.getpid(),))
    interrupted = False
    try:
        yield pool
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        if interrupted:
            for worker in mp.active_children():
                worker.terminate()
        pool.shutdown(wait=True, cancel_futures=interrupted)


def run_local(cfg: SweepConfig, groups: list[list[RunConfig]]) -> Iterator[list[tuple[str, str]]]:
    """Each job in one of --workers spawn-context processes; yields each job's statuses as it ends."""
    from ddpp_bench.training import run_job  # here: a module that only parses (tune --best) loads no torch

    print(f"local backend: {cfg.workers} worker processes")
    with worker_pool(cfg.workers) as pool:
        try:
            for future in as_completed([pool.submit(run_job, group) for group in groups]):
                yield future.result()
        except KeyboardInterrupt:
            raise KeyboardInterrupt("sweep interrupted: the runs in training stopped at their last checkpoint; "
                                    "the same command resumes them") from None


def _ray_backend():
    try:
        from ddpp_bench import ray_backend
    except ImportError as err:
        if err.name != "ray" and not (err.name or "").startswith("ray."):
            raise
        raise SystemExit("--backend ray needs Ray, which is not installed: pip install 'ddpp-bench[ray]' "
                         "(scripts/setup.sh installs it with the test extras)") from None
    return ray_backend


def made_otherwise(jobs: list[RunConfig]) -> list[str]:
    """"run folder (settings)" for each job whose folder already holds a run made with other
    settings: a finished one would otherwise count as this job's result."""
    return [f"{job.run_dir} ({', '.join(diff)})" for job in jobs if (job.run_dir / "config.json").exists()
            and (diff := differing_settings(load_run_config(job.run_dir).identity(), job.identity()))]


def sweep(cfg: SweepConfig) -> dict[str, str]:
    from ddpp_bench.run_folder import finished_iterations  # reads checkpoints: torch

    check_reportable(cfg.out_root, cfg.allow_dirty)  # once, before any worker starts
    jobs = cfg.jobs()
    if others := made_otherwise(jobs):
        raise SystemExit(f"{len(others)} run folder(s) hold runs made with other settings than this sweep's: "
                         + "; ".join(others) + ". Move them away, or choose another --out-root")
    done = {job.run_dir: finished_iterations(job.run_dir) for job in jobs}
    if longer := [f"{job.run_dir} ({done[job.run_dir]})" for job in jobs if done[job.run_dir] > job.iterations]:
        raise SystemExit(f"{len(longer)} run folder(s) hold more iterations than this sweep's {jobs[0].iterations}: "
                         + "; ".join(longer) + ". Ask for as many, or choose another --out-root")
    todo = [job for job in jobs if done[job.run_dir] < job.iterations]
    total = len(jobs)
    groups = cfg.groups(todo)
    print(f"{total} runs in the grid, {total - len(todo)} finished, {len(todo)} to run "
          f"({len(groups)} jobs of up to {cfg.seeds_per_process} seeds)")
    results: dict[str, str] = {}
    start = time.perf_counter()
    statuses_by_job = (_ray_backend().run_on_ray(groups, cfg.ray, cfg.workers, cfg.out_root) if cfg.backend == "ray"
                       else run_local(cfg, groups))  # generators: nothing runs before the loop
    for statuses in statuses_by_job if groups else ():
        for run_dir, status in statuses:
            results[run_dir] = status
            print(f"[{len(results)}/{len(todo)} {time.perf_counter() - start:.0f}s] {run_dir}: {status}", flush=True)
    failed = [d for d, st in results.items() if st.startswith("FAILED")]
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed: {', '.join(failed)}")
    return results


@command
def main() -> None:
    sweep(tyro.cli(SweepConfig))


if __name__ == "__main__":
    main()
