"""Playing episodes: a round of simultaneous episodes, greedy evaluation, a planner's episode,
and the torch device agents run on. Shared by training, evaluation and the benchmarks."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from ddpp_bench.choices import TorchDevice, check_choice
from ddpp_bench.config import EVAL_SEED_OFFSET, SEED_STRIDE


def evaluation_seed_base(run_seed: int, iteration: int, eval_episodes: int) -> int:
    """The env seed of the first greedy episode evaluated after iteration ``iteration`` (from 0)
    by a run seeded ``run_seed`` that evaluates ``eval_episodes`` episodes an iteration."""
    return run_seed * SEED_STRIDE + EVAL_SEED_OFFSET + iteration * eval_episodes


def resolve_device(device: TorchDevice) -> torch.device:
    """"auto" -> CUDA where present, else the CPU."""
    if check_choice(device, TorchDevice, "device") == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda needs a CUDA device, and torch sees none (--device cpu or auto)")
    return torch.device(device)


class EpisodeRound(NamedTuple):
    returns: torch.Tensor  # (num_envs,)
    final_info: dict  # the task's info after the last step
    start_obs: torch.Tensor  # (num_envs, *obs_shape), the episodes' first observations
    best: dict  # {info key: (num_envs,) its min or max over the steps}, for the keys asked for


def run_episodes(env, agents: list, seeds: list[int], steps: int, explore: bool,
                 track: tuple[tuple[str, str], ...] = (), learners: list | None = None) -> EpisodeRound:
    """One round of ``env.num_envs`` simultaneous episodes, env i starting from episode seed
    ``seeds[i]``; ``agents[j]`` drives envs j·k .. j·k + k − 1 (k = num_envs / len(agents)) as if
    they were its own env. With ``explore`` the transitions go to their agent, then the per-step
    hooks of ``learners`` run (default: the agents'; a population's takes its members' steps).
    ``track`` names (info key, "min" or "max") to reduce over the steps."""
    learners = agents if learners is None else learners
    k = env.num_envs // len(agents)

    def policy(obs: torch.Tensor, rows: range) -> torch.Tensor:  # obs holds envs rows.start..
        actions = []
        for j in range(rows.start // k, (rows.stop - 1) // k + 1):
            lo, hi = max(rows.start, j * k), min(rows.stop, (j + 1) * k)
            actions.append(agents[j].act(obs[lo - rows.start:hi - rows.start], explore=explore,
                                         env_ids=range(lo - j * k, hi - j * k)))
        return torch.cat(actions)

    obs, _ = env.reset(seed=seeds)
    start_obs = obs.clone()
    returns = torch.zeros(env.num_envs)
    info: dict = {}
    best: dict[str, torch.Tensor] = {}
    for _ in range(steps):
        actions, (next_obs, reward, terminated, truncated, info) = env.act_and_step(policy, obs)
        reward, terminated, truncated = reward.float().cpu(), terminated.cpu(), truncated.cpu()
        returns += reward
        for key, how in track:
            value = info[key].float().cpu().reshape(-1)
            best[key] = value if key not in best else (torch.minimum if how == "min" else torch.maximum)(best[key], value)
        if explore:
            for j, agent in enumerate(agents):
                mine = slice(j * k, (j + 1) * k)
                agent.observe(obs[mine], actions[mine], reward[mine], next_obs[mine], terminated[mine], truncated[mine])
            for learner in learners:
                learner.on_step_end()
        obs = next_obs
    return EpisodeRound(returns, info, start_obs, best)


def evaluate_greedy(env, agents: list, base_seeds: list[int], episodes: int, steps: int,
                    metrics: tuple[str, ...]) -> list[tuple[list[float], dict]]:
    """For each agent (driving its k = num_envs / len(agents) envs, see run_episodes): the greedy
    returns of ``episodes`` episodes of ``steps`` steps, seeded base_seeds[j] + episode, and the
    mean final value of each info key in ``metrics``."""
    k = env.num_envs // len(agents)
    returns = [[] for _ in agents]
    finals = [{m: [] for m in metrics} for _ in agents]
    for rnd in range(math.ceil(episodes / k)):
        seeds = [base + rnd * k + i for base in base_seeds for i in range(k)]
        r, info, _, _ = run_episodes(env, agents, seeds, steps, explore=False)
        for j in range(len(agents)):
            returns[j] += r[j * k:(j + 1) * k].tolist()
            for m in metrics:
                finals[j][m] += info[m].float().cpu().reshape(-1)[j * k:(j + 1) * k].tolist()
    return [(rets[:episodes], {m: sum(v[:episodes]) / episodes for m, v in fin.items()} if episodes else {})
            for rets, fin in zip(returns, finals)]


def planner_episode(env, plan: list[int], steps: int, seed: int) -> tuple[torch.Tensor, ...]:
    """A plan's episode as transitions (obs, actions, rewards, next_obs, terminated, truncated)
    of env 0, replayed in ``env`` from episode seed ``seed`` (every env follows the plan); its
    last step ends it."""
    obs, _ = env.reset(seed=[seed] * env.num_envs)
    transitions = []
    for action in plan[:steps]:
        next_obs, reward, terminated, _, _ = env.step(torch.full((env.num_envs,), action))
        transitions.append((obs[:1].cpu(), torch.tensor([action]), reward[:1].float().cpu(), next_obs[:1].cpu(),
                            terminated[:1].cpu()))
        obs = next_obs
    obs, actions, rewards, next_obs, terminated = (torch.cat(parts) for parts in zip(*transitions))
    truncated = torch.zeros_like(terminated)
    truncated[-1] = True
    return obs, actions, rewards, next_obs, terminated, truncated
