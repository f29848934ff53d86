"""Seeds as a population: K seeds in one lockstep, their learners one after another or batched.

``python -m ddpp_bench.bench population --algos dqn ddpp --seeds 1 2 5 10 --iterations 3``

For each algorithm and K, trains seeds 0..K-1 of ``task`` under its paper schedule for
``iterations`` iterations in one lockstep (``train_seeds``; the reaching task's torch path by
default, so that the learner is what is timed), with per-seed learners and with the population
learner (``--population``), each in a fresh process and folder, the variants of one K one
after the other. A row gives the total wall time, the last iteration's (the steady state:
DQN's first iteration has few gradient steps), both over K = 1's of the same learner (the
cost of K seeds against one), and the process's peak resident memory, with its growth per
member over K = 1's (replay memories dominate it). Writes ``results/bench/population_<device>.csv``.
"""

from __future__ import annotations

import multiprocessing
import resource
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from ddpp_bench.agents import AlgoName
from typing import Literal

from ddpp_bench.choices import SimBackend, TaskId, TorchDevice
from ddpp_bench.cli import check_counts
from ddpp_bench.io import atomic_write_csv, atomic_write_text, check_replaceable, git_commit, read_csv

FIELDS = ["task", "algo", "device", "hardware", "threads", "iterations", "seeds", "learner", "wall_s", "last_iteration_s",
          "wall_over_one_seed", "last_iteration_over_one_seed", "peak_rss_mib", "rss_mib_per_extra_seed", "commit"]
KEY = ("task", "algo", "device", "seeds", "learner")  # what a row measures: a rerun replaces only these
Learner = Literal["per_seed", "population"]
TABLE_HEADER = "| algo | learner | seeds |"
LEARNERS: dict[str, bool] = {"per_seed": False, "population": True}  # -> RunConfig.population


@dataclass
class PopulationBenchConfig:
    algos: list[AlgoName] = field(default_factory=lambda: ["dqn", "ddpp"])
    seeds: list[int] = field(default_factory=lambda: [1, 2, 5, 10])
    """Population sizes K to time (seeds 0..K-1); the first is the baseline of the ratios."""
    learners: list[Learner] = field(default_factory=lambda: ["per_seed", "population"])
    task: TaskId = "PlanarReach6-v1"
    sim_backend: SimBackend = "torch"
    """The envs' backend ("torch": PlanarReach's batched path, on the agents' device)."""
    iterations: int = 3
    """Iterations of the paper schedule (M = 5 episodes of T = 30 steps each) per variant."""
    device: TorchDevice = "auto"
    threads: int = 2
    """torch CPU threads of each variant's process."""
    out_dir: Path = Path("runs/bench")
    """The CSV goes to <out_dir>/population_<device>.csv."""

    def __post_init__(self) -> None:
        check_counts(self, "seeds", "iterations", "threads")
        for name in ("seeds", "learners"):
            if len(set(getattr(self, name))) != len(getattr(self, name)):
                raise ValueError(f"PopulationBenchConfig.{name}={getattr(self, name)}: a value is given twice")


def _train(cfg: PopulationBenchConfig, algo: str, seeds: int, population: bool, out: Path, answer) -> None:
    """In a fresh process: one variant's lockstep, then its wall times and peak memory."""
    import torch

    from ddpp_bench.config import RunConfig
    from ddpp_bench.machine import device_name
    from ddpp_bench.rollout import resolve_device
    from ddpp_bench.training import train_seeds

    runs = [RunConfig(task=cfg.task, algo=algo, seed=seed, iterations=cfg.iterations, device=cfg.device,
                      sim_backend=cfg.sim_backend, torch_threads=cfg.threads, out_root=out, population=population)
            for seed in range(seeds)]
    rows = train_seeds(runs, progress=False)[0]
    walls = [float(row["wall_seconds"]) for row in rows]
    answer.send(dict(wall_s=round(walls[-1], 2), last_iteration_s=round(walls[-1] - (walls[-2] if len(walls) > 1 else 0), 2),
                     peak_rss_mib=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                     device=str(resolve_device(cfg.device)), hardware=device_name(resolve_device(cfg.device)),
                     threads=torch.get_num_threads()))


def measure(cfg: PopulationBenchConfig, algo: str, seeds: int, learner: str) -> dict:
    context = multiprocessing.get_context("spawn")  # each variant's peak memory its own
    receive, send = context.Pipe(duplex=False)
    with tempfile.TemporaryDirectory() as out:
        process = context.Process(target=_train, args=(cfg, algo, seeds, LEARNERS[learner], Path(out), send))
        process.start()
        send.close()
        try:
            result = receive.recv()
        except EOFError:  # it ended without an answer: its traceback is on stderr above
            process.join()
            raise SystemExit(f"bench population: {algo} with {seeds} seed(s), {learner} learner: the training "
                             f"process ended with exit status {process.exitcode}") from None
        process.join()
    return result


def run(cfg: PopulationBenchConfig) -> list[dict]:
    from ddpp_bench.rollout import resolve_device

    path = cfg.out_dir / f"population_{resolve_device(cfg.device).type}.csv"
    rows = []
    for algo in cfg.algos:
        baseline: dict[str, dict] = {}
        for seeds in cfg.seeds:
            for learner in cfg.learners:
                result = measure(cfg, algo, seeds, learner)
                one = baseline.setdefault(learner, dict(result, seeds=seeds))
                rows.append(dict(task=cfg.task, algo=algo, device=result["device"], hardware=result["hardware"],
                                 threads=result["threads"], iterations=cfg.iterations, seeds=seeds, learner=learner,
                                 wall_s=result["wall_s"], last_iteration_s=result["last_iteration_s"],
                                 wall_over_one_seed=round(result["wall_s"] / one["wall_s"], 3),
                                 last_iteration_over_one_seed=round(result["last_iteration_s"] / one["last_iteration_s"], 3),
                                 peak_rss_mib=result["peak_rss_mib"],
                                 rss_mib_per_extra_seed=round((result["peak_rss_mib"] - one["peak_rss_mib"])
                                                              / (seeds - one["seeds"]), 1) if seeds != one["seeds"] else "",
                                 commit=git_commit()))
                print(" ".join(f"{k}={rows[-1][k]}" for k in ("algo", "seeds", "learner", "wall_s", "last_iteration_s",
                                                             "last_iteration_over_one_seed", "peak_rss_mib")), flush=True)
    check_replaceable(path, rows, KEY)
    markdown_path = path.with_suffix(".md")
    if markdown_path.exists() and TABLE_HEADER not in markdown_path.read_text(errors="replace"):
        raise SystemExit(f"{markdown_path} exists and is not this bench's table; choose another --out-dir or remove it")
    atomic_write_csv(path, rows, FIELDS)
    atomic_write_text(markdown_path, markdown(read_csv(path)))
    print(f"wrote {path} and {markdown_path}")
    return rows


def markdown(rows: list[dict]) -> str:
    """The CSV's rows for people (docs/benchmarks.md quotes it): a row per algorithm, learner and K."""
    lines = [f"{rows[0]['task']}, {rows[0]['iterations']} iterations of the paper schedule, {rows[0]['hardware']}, "
             f"{rows[0]['threads']} torch thread(s), at {rows[0]['commit']}:", "",
             TABLE_HEADER + " wall (s) | last iteration (s) | wall / 1 seed | last iteration / 1 seed | "
             "peak RSS (MiB) | MiB per extra seed |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['algo']} | {r['learner'].replace('_', '-')} | {r['seeds']} | {r['wall_s']} | "
                     f"{r['last_iteration_s']} | {r['wall_over_one_seed']} | {r['last_iteration_over_one_seed']} | "
                     f"{r['peak_rss_mib']} | {r['rss_mib_per_extra_seed'] or '–'} |")
    return "\n".join(lines) + "\n"


def main(cfg: PopulationBenchConfig) -> None:
    run(cfg)
