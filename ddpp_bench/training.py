"""Train one agent on one task with the paper's schedule (the CLI: ``python -m ddpp_bench.run``).

Schedule (docs/method.md §2, §5): ``iterations`` x M = 5 episodes x T = 30 steps; after every
iteration, greedy evaluation episodes. Writes ``<out-root>/<task>/<algo>/seed_<k>/``:
``config.json``, ``metrics.csv`` (one row per iteration), ``checkpoint.pt`` (after every
iteration, atomically), TensorBoard event files (every numeric column of each metrics row, at
global step = samples; the greedy video of ``--video``) and ``run.lock`` (held while a process
trains the run, so a second one, e.g. a sweep started twice, stops with a message).
``--resume`` continues from the checkpoint and reproduces the uninterrupted run's metrics
exactly on CPU: every episode's env seed is a function of (seed, iteration, episode), and the
agent's state includes all its RNG state.
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from contextlib import ExitStack
from pathlib import Path
from typing import Callable

import torch
from tqdm import tqdm

from ddpp_bench.agents import make_agent
from ddpp_bench.agents.base import Agent, DivergenceError
from ddpp_bench.agents.population import Population
from ddpp_bench.config import SEED_STRIDE, RunConfig
from ddpp_bench.envs import make_env
from ddpp_bench.io import exclusive_lock
from ddpp_bench.memory_budget import check_memory
from ddpp_bench.reference_table import REFERENCE_RETURNS, planner_plan, read_reference
from ddpp_bench.rollout import (evaluate_greedy, evaluation_seed_base, planner_episode, resolve_device,
                                run_episodes)
from ddpp_bench.run_folder import RunFolder, exploration_field
from ddpp_bench.run_record import check_reportable, with_threads
from ddpp_bench.tasks import task_class

DEMO_SEED = 3_000_000  # the planner's demonstration episode (the reaching tasks ignore it: no randomness)


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C while runs trained: ``done`` iterations of each are in its checkpoint, so that a
    resume continues the run exactly as if it had not stopped."""

    def __init__(self, done: int, run_dirs: list[Path]):
        self.done, self.run_dirs = done, run_dirs
        super().__init__(f"interrupted at iteration {done + 1}: {', '.join(map(str, run_dirs))} "
                         + (f"keep{'s' if len(run_dirs) == 1 else ''} {done} finished iteration(s) in the checkpoint"
                            if done else "had no finished iteration to keep, and nothing of it was left"))

    def __reduce__(self):  # re-raised from a worker process with its runs
        return type(self), (self.done, self.run_dirs)


class RunDiverged(SystemExit):
    """Runs stopped because their agents' numbers are no longer finite (the last good
    checkpoint of each is kept). A SystemExit, so the CLI prints the message and exits; the
    tuner prunes the trials whose runs they are (``run_dirs``)."""

    def __init__(self, message: str, run_dirs: list[Path]):
        super().__init__(message)
        self.run_dirs = run_dirs

    def __reduce__(self):  # re-raised from a worker process with its runs
        return type(self), (self.code, self.run_dirs)


def train(cfg: RunConfig, progress: bool = True) -> list[dict]:
    """Run (or resume) training; returns the metric rows."""
    return train_seeds([cfg], progress)[0]


def _check_lockstep(cfgs: list[RunConfig], root: Path | None) -> None:
    """Runs trained together share one env and one schedule: they may differ in their seed, their
    folder (out_root) and their algorithm's settings (a tuner's trials; a population checks which
    of those it can batch), in nothing else."""
    if not cfgs:
        raise ValueError("train_seeds needs at least one RunConfig")
    dirs = [c.run_dir if root is None else Path(root) / c.run_subdir for c in cfgs]
    if len(set(dirs)) != len(dirs):
        raise ValueError(f"runs trained together need folders of their own, got {[str(d) for d in dirs]}")
    own = {"seed", "out_root", cfgs[0].agent_config_field}
    for c in cfgs[1:]:
        diff = [f.name for f in dataclasses.fields(RunConfig)
                if f.name not in own and getattr(c, f.name) != getattr(cfgs[0], f.name)]
        if diff:
            raise ValueError(f"runs trained together may differ only in {', '.join(sorted(own))}; {c.run_dir} "
                             f"differs in {', '.join(diff)}")


@dataclasses.dataclass
class SeedRun:
    """One seed of a lockstep: its settings, its folder (lock, resume, files), its agent, the
    metric rows and wall time so far, and the planner's value of its start state."""

    cfg: RunConfig
    folder: RunFolder
    agent: Agent
    rows: list[dict]
    wall: float
    planner_value: float | None = None


def train_seeds(cfgs: list[RunConfig], progress: bool = True, root: Path | None = None,
                on_saved: Callable[[], None] | None = None) -> list[list[dict]]:
    """Train (or resume) runs of one schedule (_check_lockstep) in lockstep in this process: one
    env of len(cfgs) x num_envs envs, each run's agent driving its own num_envs of them. Every run
    gets its own folder and the metrics it would get trained alone (same episode seeds, same
    agent RNG; on CPU bit for bit, wall_seconds aside: each run is charged the lockstep time).
    ``root``: the run folders' root instead of out_root (see RunFolder); ``on_saved`` is called
    after every iteration's files are written. Returns the metric rows of each run."""
    cfgs = _lockstep_configs(cfgs, root)
    cfg = cfgs[0]
    for out_root in dict.fromkeys(c.out_root for c in cfgs):
        check_reportable(out_root, cfg.allow_dirty)
    # Every check before a folder is made: a named table missing or malformed, demonstrations
    # without a plan, memories that cannot fit.
    read_reference(cfg.reference)
    if cfg.demos.episodes_per_iteration and _planner_plan(cfg) is None:
        raise SystemExit(f"--demos needs a planner plan for {cfg.task} in {cfg.reference or REFERENCE_RETURNS}; "
                         f"run ddpp-bench reference --tasks {cfg.task} --out <table> and pass "
                         "--reference <table> (deterministic reaching tasks only)")
    check_memory(cfgs)
    torch.set_num_threads(cfg.torch_threads)
    device = resolve_device(cfg.device)
    name = f"s{cfg.seed}" if len(cfgs) == 1 else f"seeds {','.join(str(c.seed) for c in cfgs)}"
    if progress:  # making the env can take minutes (the cloth's first build compiles its kernels)
        print(f"{cfg.task} {cfg.algo} {name}: making the env and the agent(s)", flush=True)
    with ExitStack() as cleanup:
        env, runs, start = _open_seed_runs(cfgs, root, device, cleanup)
        if start > cfg.iterations:  # its result would stand for a run of another schedule
            raise SystemExit(f"{', '.join(str(r.folder.dir) for r in runs)} already hold {start} iterations, more "
                             f"than the {cfg.iterations} asked for; ask for {start}, or choose another --out-root")
        if start >= cfg.iterations:
            for run in runs:
                run.folder.keep_finished_record()
            print(f"{', '.join(str(r.folder.dir) for r in runs)}: already finished ({start} iterations)")
            return [r.rows for r in runs]
        for index, run in enumerate(runs):
            run.folder.write_config(device, start, dict(seeds=len(runs), index=index, population=cfg.population))
            run.planner_value = planner_start_value(run.cfg)
        learners = [Population([run.agent for run in runs])] if cfg.population else [run.agent for run in runs]
        demo = demonstration(env, cfg) if cfg.demos.episodes_per_iteration else None
        bar = tqdm(range(start, cfg.iterations), initial=start, total=cfg.iterations,
                   desc=f"{cfg.task} {cfg.algo} {name}", disable=not progress)
        try:
            for it in bar:
                _train_iteration(env, runs, learners, it, demo)
                if on_saved is not None:
                    on_saved()
                last = runs[0].rows[-1]
                bar.set_postfix(samples=last["samples"], ret=f"{last['train_return_mean']:.2f}",
                                greedy=f"{last['greedy_return']:.2f}" if last["greedy_return"] != "" else "-",
                                grad=last["gradient_steps"])
        except KeyboardInterrupt:  # RunFolder.save writes atomically: the last checkpoint is whole
            # what the checkpoints keep, not the rows in memory: Ctrl-C may come while one is written
            raise RunInterrupted(min(r.folder.kept for r in runs), [r.folder.dir for r in runs]) from None
        bar.close()
    if cfg.video:
        from ddpp_bench.evaluate import EvalConfig, evaluate

        for run in runs:
            evaluate(EvalConfig(run=run.folder.dir, episodes=1, video=True))
    return [r.rows for r in runs]


def _lockstep_configs(cfgs: list[RunConfig], root: Path | None) -> list[RunConfig]:
    """The runs' settings with one thread count for the lockstep (the first run's: given,
    recorded, or this machine's cores), refused unless they may train together (_check_lockstep)."""
    threads = with_threads(cfgs[0], run_dir=None if root is None else Path(root) / cfgs[0].run_subdir).torch_threads
    cfgs = [dataclasses.replace(c, torch_threads=threads) for c in cfgs]
    _check_lockstep(cfgs, root)
    return cfgs


def _open_seed_runs(cfgs: list[RunConfig], root: Path | None, device: torch.device,
                    cleanup: ExitStack) -> tuple[object, list[SeedRun], int]:
    """The per-seed folder state: each folder locked (one training process per run folder: a
    second would interleave their files) and removed at the end if nothing was written, the
    lockstep's env, and each seed's agent resumed from its checkpoint. Returns the env, the
    seeds' runs and the iteration they resume at (refused unless all resume at the same one)."""
    cfg = cfgs[0]
    folders = [RunFolder(c, None if root is None else Path(root) / c.run_subdir) for c in cfgs]
    for c, folder in zip(cfgs, folders):
        cleanup.enter_context(exclusive_lock(folder.dir / "run.lock", f"another process is training {folder.dir}"))
        cleanup.callback(folder.remove_if_unused, c.out_root if root is None else Path(root))
    try:
        env = make_env(cfg.task, num_envs=len(cfgs) * cfg.num_envs, seed=cfg.seed, sim_backend=cfg.sim_backend,
                       agent_obs=cfg.agent_obs)
    except ValueError as err:  # make_env's refusal of settings (e.g. an observation the task has not)
        raise SystemExit(f"{cfg.task}: {err}") from None
    cleanup.callback(env.close)
    for folder in folders:
        cleanup.callback(folder.close)
    agents = [make_agent(c.algo, env.obs_shape, env.num_actions, c.agent_config(), device, c.seed) for c in cfgs]
    loaded = [folder.resume(agent) for folder, agent in zip(folders, agents)]
    starts = {folder.dir: start for folder, (start, _, _) in zip(folders, loaded)}
    if len(set(starts.values())) > 1:
        raise SystemExit("runs trained together must be at the same iteration to resume together; "
                         + ", ".join(f"{d}: {n}" for d, n in starts.items()) + ". Resume them one at a time.")
    runs = [SeedRun(c, folder, agent, rows, wall)
            for c, folder, agent, (_, rows, wall) in zip(cfgs, folders, agents, loaded)]
    return env, runs, loaded[0][0]


def _train_iteration(env, runs: list[SeedRun], learners: list, it: int, demo: tuple[torch.Tensor, ...] | None) -> None:
    """Iteration ``it`` of every seed: the planner's demonstrations, M training episodes (in
    rounds of num_envs per seed; ``learners``, the seeds' agents or their Population, update),
    the update at the iteration's end, the greedy evaluation; then each seed's metric row
    (iteration_row) appended and its folder saved."""
    cfg = runs[0].cfg
    M, T, k = cfg.episodes_per_iteration, cfg.steps_per_episode, cfg.num_envs
    task = task_class(cfg.task)
    track = (task.exploration_metric,)
    t0 = time.perf_counter()
    train_returns = [[] for _ in runs]
    start_obs, explored = [[] for _ in runs], [[] for _ in runs]
    for run in runs:
        for _ in range(cfg.demos.episodes_at(it)):
            run.agent.add_demonstrations(*demo)
    agents = [run.agent for run in runs]
    for rnd in range(M // k):
        seeds = [run.cfg.seed * SEED_STRIDE + it * M + rnd * k + i for run in runs for i in range(k)]
        episodes = run_episodes(env, agents, seeds, T, explore=True, track=track, learners=learners)
        for j, run in enumerate(runs):
            mine = slice(j * k, (j + 1) * k)
            train_returns[j] += episodes.returns[mine].tolist()
            start_obs[j].append(episodes.start_obs[mine])
            explored[j] += episodes.best[track[0][0]][mine].tolist()
        for learner in learners:
            learner.on_episode_end(k)
        _check_finite(runs, it)
    for agent in agents:
        agent.on_iteration_end()
    beliefs = [agent.diagnose(torch.cat(obs)) for agent, obs in zip(agents, start_obs)]
    evals = evaluate_greedy(env, agents, [evaluation_seed_base(run.cfg.seed, it, cfg.eval_episodes) for run in runs],
                            cfg.eval_episodes, T, task.episode_metrics)
    elapsed = time.perf_counter() - t0
    _check_finite(runs, it)  # all before any is saved: the others resume together from the same iteration
    for j, (run, (greedy, finals)) in enumerate(zip(runs, evals)):
        run.wall += elapsed
        best = (min if track[0][1] == "min" else max)(explored[j])
        run.rows.append(iteration_row(run, it, train_returns[j], greedy, finals, beliefs[j], best))
        run.folder.save(run.agent, it + 1, run.rows, run.wall)


def iteration_row(run: SeedRun, it: int, train_returns: list[float], greedy: list[float], finals: dict,
                  belief: dict, explored_best: float) -> dict:
    """What a metrics row records of a seed's iteration (run_folder.metric_fields names the
    columns): returns, greedy evaluation, the agent's counters, its belief at the start state,
    the best exploration metric of its training episodes and the wall time so far."""
    return (_metric_row(run.cfg, it, run.agent, train_returns, greedy, finals, run.wall)
            | _belief_fields(belief, run.planner_value) | {exploration_field(run.cfg.task): round(explored_best, 6)})


def planner_start_value(cfg: RunConfig) -> float | None:
    """The planner's discounted return-to-go from the start state at the agent's discount, for a
    task with one plan in cfg.reference (the task class computes it); else None."""
    plan = planner_plan(cfg.task, cfg.reference)
    return None if plan is None else task_class(cfg.task).plan_start_value(plan, cfg.agent_config().gamma)


def _planner_plan(cfg: RunConfig) -> list[int] | None:
    """The planner's plan for the run's task in cfg.reference (deterministic tasks only)."""
    return planner_plan(cfg.task, cfg.reference) if task_class(cfg.task).deterministic else None


def demonstration(env, cfg: RunConfig) -> tuple[torch.Tensor, ...]:
    """The planner's episode as transitions (see planner_episode)."""
    return planner_episode(env, _planner_plan(cfg), cfg.steps_per_episode, DEMO_SEED)


def _belief_fields(belief: dict, planner_value: float | None) -> dict:
    return dict(start_value=round(belief["value"], 6), start_policy_entropy=round(belief["policy_entropy"], 6),
                planner_start_value="" if planner_value is None else round(planner_value, 6))


def _metric_row(cfg: RunConfig, it: int, agent, train_returns: list[float], greedy: list[float],
                finals: dict, wall: float) -> dict:
    stats = agent.stats()
    subproblems = "iteration_subproblems" in stats  # the DDPP family
    tr = torch.tensor(train_returns)
    row = dict(iteration=it + 1, samples=(it + 1) * cfg.episodes_per_iteration * cfg.steps_per_episode,
               train_return_mean=round(tr.mean().item(), 6),
               train_return_std=round(tr.std(unbiased=False).item(), 6),
               greedy_return=round(sum(greedy) / len(greedy), 6) if greedy else "",
               gradient_steps=int(stats["gradient_steps"]),
               subproblem_cap_hits=int(stats.get("subproblem_cap_hits", 0)),
               subproblems_converged=int(stats["iteration_subproblems_converged"]) if subproblems else "",
               subproblem_end_loss=round(stats["iteration_subproblem_end_loss"], 6) if subproblems else "",
               masked_steps=int(stats["masked_steps"]) if subproblems and cfg.population else "",
               wall_seconds=round(wall, 2))
    return row | {f"greedy_final_{m}": round(v, 6) for m, v in finals.items()}


def _check_finite(runs: list[SeedRun], iteration: int) -> None:
    """Every run's agent checked for non-finite numbers; RunDiverged names each that diverged."""
    diverged = []
    for run in runs:
        try:
            run.agent.check_finite()
        except DivergenceError as err:
            kept = (f"The last good checkpoint and metrics (iteration {iteration}) are kept in {run.folder.dir}"
                    if iteration else f"No iteration finished, so {run.folder.dir} holds no checkpoint")
            diverged.append((run.folder.dir, f"{err}. {kept}"))
    if diverged:
        raise RunDiverged(f"diverged in iteration {iteration + 1}: " + "; ".join(why for _, why in diverged),
                          [folder for folder, _ in diverged]) from None


def run_job(cfgs: list[RunConfig], root: Path | None = None,
            on_saved: Callable[[], None] | None = None) -> list[tuple[str, str]]:
    """Train one job's runs (see train_seeds for root and on_saved); returns (run folder under
    out_root, status line) for each run. Failures are reported, not raised."""
    try:
        results = []
        for cfg, rows in zip(cfgs, train_seeds(cfgs, progress=False, root=root, on_saved=on_saved)):
            last = rows[-1]
            results.append((str(cfg.run_dir), f"done: greedy {last['greedy_return']}, train "
                            f"{last['train_return_mean']}, {last['gradient_steps']} grad steps, {last['wall_seconds']} s"))
        return results
    except BaseException as err:  # report and go on with the other runs
        detail = str(err) if isinstance(err, SystemExit) else traceback.format_exc(limit=3)
        return [(str(cfg.run_dir), f"FAILED: {detail}") for cfg in cfgs]
