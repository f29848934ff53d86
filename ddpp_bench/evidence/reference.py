"""Reference returns per task: a random policy and, for the reaching tasks, never moving and a planner.

``ddpp-bench reference --tasks PlanarReach6-v1 PlanarReach15-v1``
``ddpp-bench reference --tasks FlipCloth-v0 --policies planner --cloth-planner-episodes 3``

- random: uniform random actions for ``random_episodes`` episodes in the task itself; mean
  and std of the episode return.
- never_move (reaching tasks): the return of holding the arm in its start pose all episode,
  exactly T x r(start) by the kinematics.
- planner (the reaching tasks, deterministic): beam search over the exact kinematics
  (``planar_fk``, which the tests check against the simulated arm), for the task's own reading
  of the reward (``paper_reward``). Partial sequences are
  ranked by the return they would get if the arm stopped where it is (return so far minus the
  current distance times the steps left: always achievable, with the 0-increment action);
  the ``beam_width`` best are kept, duplicates of the same joint state merged. The best
  sequence is then refined by local search (replace any one action by any other while that
  raises the return). The result is a lower bound on the optimal return.
- greedy_planner (reaching): the action of the best next reward at every step (ties: the
  lowest action). Under the distance reading it never moves, since no single action raises
  the reward from the straight start pose.
- planner (FlipCloth): lookahead in the simulator itself. Before every action it tries each
  candidate action on a copy of the env's state (``get_state_dict`` / ``set_state_dict``,
  which carry the cloth and restore it exactly) and takes the one with the highest true
  reward: the task's own, 5 x the red fraction of the rendered head-camera image. With
  ``cloth_lookahead_depth`` d > 1 a candidate is scored by its reward plus the best reward
  sum of the d - 1 actions after it, expanding only the ``cloth_lookahead_width`` best
  candidates (by reward) at each level (the reference planner: d = 2; d = 1, the best next
  reward, is the ``greedy_planner`` row). One episode per jittered placement (episode seeds
  ``seed`` .. ``seed + episodes - 1``); mean and std over the episodes. A run stopped part way
  resumes with the episodes it finished (kept beside ``--out`` until the row is written).
- ceiling (FlipCloth): the reward of the task's solved state (``show_solved_state``: the cloth
  turned over on its own footprint) at every step of an episode, per jittered placement.

Writes ``--out`` (task, policy, episodes, return_mean, return_std, ...), replacing the rows of
the (task, policy) pairs computed and keeping the others. The table that runs and the
leaderboard read by default ships with the package (``reference_table.REFERENCE_RETURNS``); to
change it, compute into ``--out ddpp_bench/data/reference_returns.csv``. The leaderboard's normalized score
is (R - R_random) / (R_planner - R_random).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import multiprocessing as mp
import shutil
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import torch
import tyro

from ddpp_bench.config import Schedule
from ddpp_bench.envs import make_env
from ddpp_bench.io import atomic_write_csv, atomic_write_json, check_own_table, read_csv_header
from ddpp_bench.reference_table import FIELDS, Policy, read_reference
from ddpp_bench.tasks import TaskId, flip_cloth, task_class
from ddpp_bench.tasks.planar_reach import (EPISODE_STEPS, INCREMENTS, action_deltas, paper_reward,
                                           planar_fk, sequence_rewards)
from ddpp_bench.cli import command


@dataclass
class ReferenceConfig:
    tasks: list[TaskId] = field(default_factory=lambda: ["PlanarReach6-v1", "PlanarReach15-v1"])
    policies: list[Policy] = field(default_factory=lambda: ["random", "never_move", "planner", "greedy_planner", "ceiling"])
    """Reference policies to compute; the table's rows of the others are kept."""
    random_episodes: int = 1000
    """Episodes of the random policy (at least 1000 for the reaching tasks' table)."""
    beam_width: int = 5000
    """Partial action sequences kept per step by the planner."""
    joint_strides: list[int] = field(default_factory=lambda: [1, 2, 3, 5])
    """Planner variants: beam over every s-th joint only (long arms reach better as a few long
    links), each refined over all actions; the best variant is reported."""
    stop_weights: list[float] = field(default_factory=lambda: [0.6, 1.0])
    """Planner variants: weight of the 'if it stopped here' look-ahead in the beam ranking."""
    cloth_planner_episodes: int = 5
    """Jittered FlipCloth episodes of the cloth planner (depth 2, width 3: 144 simulated actions
    per action, about 4,200 an episode), of the greedy planner (depth 1: 36 per action) and of
    the ceiling (one render an episode)."""
    cloth_lookahead_depth: int = 2
    """Actions the cloth planner looks ahead (the greedy planner's row is depth 1: the best
    next reward)."""
    cloth_lookahead_width: int = 3
    """Candidates expanded at each further level of a deeper lookahead (depth > 1 only)."""
    cloth_candidates: list[int] = field(default_factory=lambda: list(range(flip_cloth.FlipClothEnv.num_actions)))
    """Actions the cloth planner tries (default all 36; a subset for quick looks)."""
    cloth_planner_workers: int = 1
    """Processes that run the cloth planner's episodes side by side, one env each."""
    seed: int = 0
    torch_threads: int = 1
    """torch CPU threads. 1 by default: the cloth's substeps are small ops, and lavapipe's
    render threads share the cores (2 threads made the cloth planner over 10x slower on 2
    busy cores)."""
    out: Path = Path("runs/reference_returns.csv")
    """The table to write into (its rows of other tasks and policies are kept). An existing file
    that is not a reference table is refused, unless --force."""
    force: bool = False
    """Replace --out even when it is not a reference table (nothing of it is kept)."""


def random_returns(task: str, episodes: int, seed: int) -> list[float]:
    """Returns of uniformly random actions, through the agent-facing env (camera on: the cloth
    task's reward is computed from the image)."""
    env = make_env(task, num_envs=1, seed=seed, sim_backend="cpu")
    generator = torch.Generator().manual_seed(seed)
    returns = []
    try:
        for ep in range(episodes):
            env.reset(seed=seed + ep)
            total, done = 0.0, False
            while not done:
                action = torch.randint(env.num_actions, (1,), generator=generator)
                _, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                done = bool(terminated) or bool(truncated)
            returns.append(total)
    finally:
        env.close()
    return returns


def beam_search_reach(n_links: int, beam_width: int, steps: int = EPISODE_STEPS, stop_weight: float = 1.0,
                      joint_stride: int = 1, reading: str = "parenthesised") -> tuple[float, list[int]]:
    """Best return found, and its action sequence, for the n-link reaching task under the
    reward ``reading``. The beam moves only every ``joint_stride``-th joint (a smaller tree, so
    a wider search for long arms); the local-search refinement then uses every action."""
    all_deltas = action_deltas(n_links)
    actions = torch.arange(len(all_deltas))
    allowed = actions[(actions // len(INCREMENTS)) % joint_stride == 0]
    deltas = all_deltas[allowed]
    num_actions = len(allowed)
    qpos = torch.zeros(1, n_links, dtype=torch.float64)
    returns = torch.zeros(1, dtype=torch.float64)
    history = torch.zeros(1, 0, dtype=torch.long)
    # Joint states are integer multiples of 0.0175 rad: hash them to merge duplicates.
    hash_weights = torch.randint(1, 2**40, (n_links,), generator=torch.Generator().manual_seed(0))
    for t in range(steps):
        cand_q = (qpos[:, None, :] + deltas[None]).reshape(-1, n_links)
        reward = paper_reward(planar_fk(cand_q), reading)
        cand_r = returns.repeat_interleave(num_actions) + reward
        score = cand_r + stop_weight * reward * (steps - t - 1)  # 1: the return if the arm stopped here
        order = torch.argsort(score, descending=True)
        keys = (torch.round(cand_q[order] / 0.0175).long() * hash_weights).sum(-1)
        keep = order[_first_occurrences(keys)][:beam_width]
        qpos, returns = cand_q[keep], cand_r[keep]
        history = torch.cat([history[keep // num_actions], (keep % num_actions)[:, None]], dim=1)
    best = int(torch.argmax(returns))
    return refine_plan(allowed[history[best]], n_links, reading)


def greedy_reach(n_links: int, reading: str, steps: int = EPISODE_STEPS) -> tuple[float, list[int]]:
    """Return and actions of taking the best next reward at every step (ties: the lowest action)."""
    deltas = action_deltas(n_links)
    qpos = torch.zeros(n_links, dtype=torch.float64)
    plan, total = [], 0.0
    for _ in range(steps):
        rewards = paper_reward(planar_fk(qpos + deltas), reading)
        action = int(torch.argmax(rewards))  # the first of equal maxima
        qpos, total = qpos + deltas[action], total + float(rewards[action])
        plan.append(action)
    return total, plan


def never_move_return(n_links: int, reading: str = "parenthesised", steps: int = EPISODE_STEPS) -> float:
    """The return of holding all n joints at their start angle 0 for ``steps`` steps."""
    return steps * float(paper_reward(planar_fk(torch.zeros(1, n_links, dtype=torch.float64)), reading)[0])


def refine_plan(plan: torch.Tensor, n_links: int, reading: str) -> tuple[float, list[int]]:
    """Local search: apply the best single-action replacement until none raises the return."""
    steps, num_actions = len(plan), len(INCREMENTS) * n_links
    best = sequence_rewards(plan[None], n_links, reading).sum(-1)[0]
    while True:
        variants = plan.repeat(steps * num_actions, 1)
        rows = torch.arange(steps * num_actions)
        variants[rows, rows // num_actions] = rows % num_actions
        returns = sequence_rewards(variants, n_links, reading).sum(-1)
        k = int(torch.argmax(returns))
        if returns[k] <= best + 1e-12:
            return float(best), plan.tolist()
        plan, best = variants[k], returns[k]


def _first_occurrences(keys: torch.Tensor) -> torch.Tensor:
    """Sorted indices of the first occurrence of each distinct value of ``keys``."""
    _, inverse = torch.unique(keys, return_inverse=True)
    first = torch.full((int(inverse.max()) + 1,), len(keys), dtype=torch.long)
    first.scatter_reduce_(0, inverse, torch.arange(len(keys)), "amin")
    return torch.sort(first).values


def cloth_lookahead(env, candidates: Sequence[int], depth: int = 1, width: int = 3) -> tuple[int, float, list[float]]:
    """The candidate action to take in ``env``'s current state: the one whose reward, plus the
    best reward sum of the ``depth - 1`` actions after it, is highest. Every candidate is tried
    by stepping ``env`` itself from a restored copy of the state; at depth > 1 only the
    ``width`` candidates of highest reward are looked beyond. Returns the action, its score and
    every candidate's reward (in ``candidates`` order); ``env`` is left in the state it was in."""
    task = env.unwrapped
    start = task.get_state_dict()
    rewards, after = [], []
    for action in candidates:
        task.set_state_dict(start)
        rewards.append(float(env.step(torch.tensor([action]))[1]))
        after.append(task.get_state_dict() if depth > 1 else None)
    expand = range(len(candidates)) if depth == 1 else sorted(range(len(candidates)), key=lambda i: -rewards[i])[:width]
    scores = {}
    for i in expand:
        scores[i] = rewards[i]
        if depth > 1:
            task.set_state_dict(after[i])
            scores[i] += cloth_lookahead(env, candidates, depth - 1, width)[1]
    best = max(scores, key=lambda i: (scores[i], -i))  # ties: the first candidate
    task.set_state_dict(start)
    return candidates[best], scores[best], rewards


def cloth_planner_episode(env, seed: int, candidates: Sequence[int], depth: int = 1, width: int = 3,
                          steps: int = flip_cloth.EPISODE_STEPS) -> tuple[list[float], list[int]]:
    """The rewards and actions of one FlipCloth episode (episode seed ``seed``) in which every
    action is chosen by :func:`cloth_lookahead` (its depth capped at the steps left) and then
    taken in ``env``: the return is that of a real episode."""
    env.reset(seed=seed)
    rewards, actions = [], []
    for t in range(steps):
        action, _, tried = cloth_lookahead(env, candidates, min(depth, steps - t), width)
        reward, expected = float(env.step(torch.tensor([action]))[1]), tried[list(candidates).index(action)]
        if reward != expected:
            raise RuntimeError(f"{env.unwrapped.spec.id} episode {seed}, step {t}: action {action} earned {reward}, but "
                               f"{expected} in the lookahead from the same state: set_state_dict does not "
                               "restore the state exactly")
        rewards.append(reward)
        actions.append(action)
    return rewards, actions


def finished_episodes(task: str, cfg: ReferenceConfig) -> Path:
    """Where the lookahead planner keeps each finished episode until its row is written, one
    JSON file per episode seed, beside ``--out`` in a folder named by the search: a run stopped
    part way resumes with the episodes it had finished (a deep search takes CPU-hours)."""
    search = json.dumps([task, cfg.cloth_lookahead_depth, cfg.cloth_lookahead_width, cfg.cloth_candidates])
    return Path(cfg.out).parent / f".{Path(cfg.out).stem}_planner" / hashlib.sha256(search.encode()).hexdigest()[:16]


def cloth_planner_episodes(task: str, cfg: ReferenceConfig, seeds: list[int]) -> list[float]:
    """The cloth planner's returns of the episodes with these seeds, in one env; each episode
    finished before (``finished_episodes``) is read back instead of run."""
    torch.set_num_threads(cfg.torch_threads)
    kept = finished_episodes(task, cfg)
    returns, env = [], None
    try:
        for seed in seeds:
            path = kept / f"seed_{seed}.json"
            if path.exists():
                returns.append(json.loads(path.read_text())["return"])
                print(f"{task}: planner episode {seed}: return {returns[-1]:.4f}, finished before ({path})", flush=True)
                continue
            env = env or make_env(task, num_envs=1, seed=cfg.seed, sim_backend="cpu")
            t0 = time.perf_counter()
            rewards, actions = cloth_planner_episode(env, seed, cfg.cloth_candidates, cfg.cloth_lookahead_depth,
                                                     cfg.cloth_lookahead_width)
            returns.append(sum(rewards))
            atomic_write_json(path, {"return": returns[-1], "actions": actions})
            print(f"{task}: planner episode {seed}: return {returns[-1]:.4f} "
                  f"({time.perf_counter() - t0:.0f} s), actions {' '.join(map(str, actions))}", flush=True)
    finally:
        if env is not None:
            env.close()
    return returns


def lookahead_planner_row(task: str, cfg: ReferenceConfig) -> dict:
    """The FlipCloth planner's reference row: mean and std of its return over
    ``cloth_planner_episodes`` jittered episodes (the per-episode returns in ``settings``),
    in ``cloth_planner_workers`` processes."""
    seeds = [cfg.seed + ep for ep in range(cfg.cloth_planner_episodes)]
    workers = min(cfg.cloth_planner_workers, len(seeds))
    shares = [seeds[w::workers] for w in range(workers)]
    if workers == 1:
        results = [cloth_planner_episodes(task, cfg, seeds)]
    else:  # spawn, as make_env's CPU workers: a fork would inherit torch's and the renderer's threads
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(cloth_planner_episodes, [task] * workers, [cfg] * workers, shares))
    by_seed = {seed: ret for share, rets in zip(shares, results) for seed, ret in zip(share, rets)}
    returns = [by_seed[seed] for seed in seeds]
    search = f"lookahead_depth={cfg.cloth_lookahead_depth}"
    if cfg.cloth_lookahead_depth > 1:
        search += f"; lookahead_width={cfg.cloth_lookahead_width}"
    all_actions = cfg.cloth_candidates == list(range(task_class(task).num_actions))
    candidates = "all" if all_actions else " ".join(map(str, cfg.cloth_candidates))
    settings = (f"{search}; candidates={candidates}; reward=head camera; "
                f"seeds={cfg.seed}-{cfg.seed + len(returns) - 1}; returns={' '.join(f'{r:.4f}' for r in returns)}")
    return dict(task=task, policy="planner", episodes=len(returns), return_mean=round(statistics.mean(returns), 4),
                return_std=round(statistics.pstdev(returns), 4), settings=settings)


def greedy_lookahead_row(task: str, cfg: ReferenceConfig) -> dict:
    """The cloth planner at depth 1 (the action with the best next reward), kept as a row
    beside the deeper reference planner."""
    return lookahead_planner_row(task, replace(cfg, cloth_lookahead_depth=1)) | dict(policy="greedy_planner")


def beam_search_planner_row(task: str, cfg: ReferenceConfig) -> dict:
    """The reaching planner's reference row: the best beam-search variant's return and plan."""
    facts = task_class(task)
    n_links = facts.default_n_links
    variants = [(beam_search_reach(n_links, cfg.beam_width, stop_weight=w, joint_stride=s,
                                   reading=facts.default_reward_reading), s, w)
                for s in cfg.joint_strides if s < n_links for w in cfg.stop_weights]
    (best, plan), stride, weight = max(variants, key=lambda v: v[0][0])
    settings = f"beam_width={cfg.beam_width}; joint_stride={stride}; stop_weight={weight}"
    return dict(task=task, policy="planner", episodes=1, return_mean=round(best, 4), return_std=0.0, settings=settings,
                plan=" ".join(map(str, plan)))


def check_config(cfg: ReferenceConfig) -> None:
    for name in ("tasks", "policies", "joint_strides", "stop_weights"):
        if not getattr(cfg, name):
            raise SystemExit(f"--{name.replace('_', '-')} is given no values; name at least one")
    if min(cfg.joint_strides) < 1:
        raise SystemExit(f"--joint-strides must be >= 1 (every k-th joint moves), got {cfg.joint_strides}")
    if not all(math.isfinite(w) and w >= 0 for w in cfg.stop_weights):
        raise SystemExit(f"--stop-weights must be finite and >= 0 (the weight of the return if the arm stopped), "
                         f"got {cfg.stop_weights}")
    if cfg.out.exists() and not cfg.force:
        if set(read_csv_header(cfg.out) or ()) == set(FIELDS) - {"plan"}:
            raise SystemExit(f"{cfg.out} is a reference table from before its plan column; write to a new --out "
                             "(that file is left as it is)")
        check_own_table(cfg.out, FIELDS)
    for task in cfg.tasks:
        task_class(task)  # raises on an unknown task
    if cfg.random_episodes < 1 or cfg.beam_width < 1 or cfg.torch_threads < 1:
        raise SystemExit("random_episodes, beam_width and torch_threads must be >= 1")
    episodes = max(cfg.random_episodes, cfg.cloth_planner_episodes)  # episode seeds seed .. seed + episodes - 1
    if not 0 <= cfg.seed <= 2**32 - episodes:
        raise SystemExit(f"seed={cfg.seed} with {episodes} episodes: the episode seeds must lie in [0, 2**32) "
                         "(numpy's RandomState, ManiSkill's, takes no others); seed must be >= 0, and seed + episodes "
                         "at most 2**32")
    cloth = ("cloth_planner_episodes", "cloth_lookahead_depth", "cloth_lookahead_width", "cloth_planner_workers")
    if any(getattr(cfg, name) < 1 for name in cloth):
        raise SystemExit(f"{', '.join(cloth)} must be >= 1")
    num_actions = flip_cloth.FlipClothEnv.num_actions
    if (not cfg.cloth_candidates or len(set(cfg.cloth_candidates)) != len(cfg.cloth_candidates)
            or not all(0 <= a < num_actions for a in cfg.cloth_candidates)):
        raise SystemExit(f"cloth_candidates must be distinct actions in 0..{num_actions - 1}, got {cfg.cloth_candidates}")


def random_row(task: str, cfg: ReferenceConfig) -> dict:
    rets = random_returns(task, cfg.random_episodes, cfg.seed)
    return dict(task=task, policy="random", episodes=len(rets), return_mean=round(statistics.mean(rets), 4),
                return_std=round(statistics.pstdev(rets), 4), settings=f"seed={cfg.seed}")


def never_move_row(task: str, cfg: ReferenceConfig) -> dict:
    facts = task_class(task)
    return dict(task=task, policy="never_move", episodes=1,
                return_mean=round(never_move_return(facts.default_n_links, facts.default_reward_reading), 4),
                return_std=0.0, settings=f"steps={EPISODE_STEPS}")


def greedy_reach_row(task: str, cfg: ReferenceConfig) -> dict:
    """The reaching tasks' greedy planner row (:func:`greedy_reach`), with its plan."""
    facts = task_class(task)
    total, plan = greedy_reach(facts.default_n_links, facts.default_reward_reading)
    return dict(task=task, policy="greedy_planner", episodes=1, return_mean=round(total, 4), return_std=0.0,
                settings="best next reward", plan=" ".join(map(str, plan)))


def ceiling_row(task: str, cfg: ReferenceConfig) -> dict:
    """The task's physical ceiling over ``cloth_planner_episodes`` jittered episodes: T = 30 times
    the reward of its solved state (``show_solved_state``) from each episode's start."""
    env = make_env(task, num_envs=1, seed=cfg.seed, sim_backend="cpu")
    seeds = [cfg.seed + ep for ep in range(cfg.cloth_planner_episodes)]
    returns = []
    try:
        for seed in seeds:
            env.reset(seed=seed)
            solved = env.unwrapped
            solved.show_solved_state()
            reward = float(solved.compute_dense_reward(None, None, solved.evaluate())[0])
            returns.append(reward * Schedule().steps_per_episode)
    finally:
        env.close()
    return dict(task=task, policy="ceiling", episodes=len(returns), return_mean=round(statistics.mean(returns), 4),
                return_std=round(statistics.pstdev(returns), 4),
                settings=f"solved state at every step; seeds={seeds[0]}-{seeds[-1]}; "
                         f"returns={' '.join(f'{r:.4f}' for r in returns)}")


# what computes each reference row: the policy, and for the planners the task's reference_planner
REFERENCE_ROWS = {"random": random_row, "never_move": never_move_row, "ceiling": ceiling_row,
                  ("planner", "beam_search"): beam_search_planner_row, ("greedy_planner", "beam_search"): greedy_reach_row,
                  ("planner", "lookahead"): lookahead_planner_row, ("greedy_planner", "lookahead"): greedy_lookahead_row}


def compute(cfg: ReferenceConfig) -> list[dict]:
    check_config(cfg)
    torch.set_num_threads(cfg.torch_threads)
    new_rows = []
    for task in cfg.tasks:
        facts = task_class(task)
        for policy in cfg.policies:
            if policy not in facts.reference_policies:
                continue  # e.g. never_move on the cloth: no action holds its start state
            planner = policy in ("planner", "greedy_planner")
            row = REFERENCE_ROWS[(policy, facts.reference_planner) if planner else policy](task, cfg)
            new_rows.append(row)
            print(f"{task}: {policy} {row['return_mean']} ± {row['return_std']} ({row['episodes']} episodes; "
                  f"{row['settings'][:60]})", flush=True)
    old = read_reference(cfg.out) if cfg.out.exists() and not cfg.force else []
    atomic_write_csv(cfg.out, merged_rows(old, new_rows), FIELDS)
    searches = [cfg] * ("planner" in cfg.policies) + [replace(cfg, cloth_lookahead_depth=1)] * ("greedy_planner" in cfg.policies)
    for task in cfg.tasks:  # their rows hold the finished episodes now
        for search in searches:
            shutil.rmtree(finished_episodes(task, search), ignore_errors=True)
            with contextlib.suppress(OSError):  # unless a stopped run of another search still needs it
                finished_episodes(task, search).parent.rmdir()
    print(f"wrote {cfg.out}")
    return new_rows


def merged_rows(old: list[dict], new: list[dict]) -> list[dict]:
    """The table ``old`` with its rows of the (task, policy) pairs in ``new`` replaced in place
    and the other new rows appended."""
    pending = {(r["task"], r["policy"]): r for r in new}
    return [pending.pop((r["task"], r["policy"]), r) for r in old] + list(pending.values())


@command
def main() -> None:
    compute(tyro.cli(ReferenceConfig))


if __name__ == "__main__":
    main()
