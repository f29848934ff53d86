"""How far each exploring policy reaches before it has learned anything: the closest approach
to the target of untrained agents' exploration on the reaching tasks.

``ddpp-bench exploration-probe --tasks PlanarReach6-v1 PlanarReach15-v1``

Every agent's first episodes act with a freshly initialised network (``act(obs, explore=True)``
at the config's settings: DDPP's softmax at η, DQN's ε at its start, a bootstrapped agent's
head of the episode with its random prior). How close those episodes come to the target bounds
what the first iterations can learn from (results/DIAGNOSIS.md §1), so the probe separates the
reach of a behaviour policy from the learning that follows it. Two policies without a network
frame it: ``uniform`` (a uniformly random action every step) and ``one_action`` (one uniformly
drawn action repeated all episode: commitment without any judgement).

Each policy runs ``episodes`` episodes at once for every agent seed, on the task's batched
torch path (the ManiSkill task's observations, bit for bit). A row per (task, policy,
settings): the closest L1 distance of each episode to the target (mean, 10th percentile, min),
and the share of episodes that came within 0.2 m, 0.1 m and the task's success threshold. The
baselines are computed with every call (the same seeds give the same rows). Writes ``--out``,
replacing its rows of the same (task, policy, settings, episodes, agent seeds) and keeping the
others.
"""

from __future__ import annotations

import dataclasses
import statistics
from pathlib import Path
from typing import get_args

import torch
import tyro

from ddpp_bench.agents import AlgoName, config_type, make_agent
from ddpp_bench.agents.configs import changed_fields
from ddpp_bench.choices import TaskId
from ddpp_bench.config import CONFIG_FIELDS, AgentConfigGroups
from ddpp_bench.envs import make_env
from ddpp_bench.io import atomic_write_csv, check_own_table, git_commit, read_csv
from ddpp_bench.machine import device_name
from ddpp_bench.run_record import check_reportable
from ddpp_bench.config import parse_seeds
from ddpp_bench.tasks.planar_reach import EPISODE_STEPS, PlanarReachEnv
from ddpp_bench.cli import check_counts, check_values, command

BASELINES = ("uniform", "one_action")
FIELDS = ["task", "policy", "settings", "episodes", "start_l1_dist", "closest_mean", "closest_p10", "closest_min",
          "share_within_0.2", "share_within_0.1", "share_within_success", "agent_seeds", "device", "commit"]


@dataclasses.dataclass
class ProbeConfig(AgentConfigGroups):
    """An agent acts with its group's settings (--ddpp.eta, --boot-ddpp.prior-scale, ...)."""

    tasks: list[TaskId] = dataclasses.field(default_factory=lambda: ["PlanarReach6-v1"])
    """Reaching tasks with a batched torch path (the v1 tasks)."""
    algos: list[AlgoName] = dataclasses.field(default_factory=lambda: [
        "ddpp", "duel_ddpp", "dqn", "duel_dqn", "mdqn", "drq", "bootstrapped_ddpp", "bootstrapped_dqn"])
    """Agents whose untrained exploration is probed (with their group's settings: by default the
    config defaults, the paper's numbers), beside the ``uniform`` and ``one_action`` policies."""
    episodes: int = 64
    """Episodes per agent seed (run as one batch of envs)."""
    seeds: str = "0-4"
    """Agent seeds (network initialisation and action draws), e.g. '0-4'."""
    out: Path = Path("results/diagnosis/exploration_probe.csv")
    allow_dirty: bool = False
    """Write into results/, the published archive, from a tree with uncommitted code (refused by
    default: a published row names the code that made it)."""

    def __post_init__(self):
        check_values(self, "tasks")
        check_counts(self, "episodes")
        parse_seeds(self.seeds)


def closest_approaches(task: str, policy: str, episodes: int, seed: int, agent_config=None) -> tuple[torch.Tensor, float]:
    """The smallest tip-to-target L1 distance (episodes,) of each episode of one batch, the start
    included, with ``policy`` (a baseline, or a fresh agent seeded ``seed`` with ``agent_config``,
    default: its config's defaults); and the start's."""
    env = make_env(task, num_envs=episodes, seed=seed, sim_backend="torch", device="cpu")
    choose = policy_chooser(policy, env.obs_shape, env.num_actions, episodes, seed, agent_config)
    obs, info = env.reset()
    start = float(info["l1_dist"][0])
    closest = info["l1_dist"].clone()
    for _ in range(EPISODE_STEPS):
        obs, _, _, _, info = env.step(choose(obs))
        closest = torch.minimum(closest, info["l1_dist"])
    return closest, start


def policy_chooser(policy: str, obs_shape: tuple[int, ...], num_actions: int, episodes: int, seed: int,
                   agent_config=None):
    """``choose(obs)``: the actions (episodes,) of a baseline policy or of a fresh agent."""
    generator = torch.Generator().manual_seed(seed)
    if policy == "uniform":
        return lambda obs: torch.randint(num_actions, (episodes,), generator=generator)
    if policy == "one_action":
        held = torch.randint(num_actions, (episodes,), generator=generator)
        return lambda obs: held
    agent = make_agent(policy, obs_shape, num_actions, agent_config, seed=seed)
    return lambda obs: agent.act(obs, explore=True)


def settings_of(agent_config) -> str:
    """The fields of ``agent_config`` that differ from its defaults, as ``name=value`` pairs
    ("defaults" where none does; "" for a baseline policy)."""
    if agent_config is None:
        return ""
    return " ".join(f"{name}={value}" for name, value in changed_fields(agent_config).items()) or "defaults"


def row_key(row: dict) -> tuple[str, ...]:
    """What a row measured: task, policy, settings, episodes and agent seeds."""
    return tuple(str(row[name]) for name in ("task", "policy", "settings", "episodes", "agent_seeds"))


def probe(cfg: ProbeConfig) -> list[dict]:
    seeds = parse_seeds(cfg.seeds)
    for task in cfg.tasks:
        try:
            make_env(task, num_envs=1, sim_backend="torch", device="cpu")
        except ValueError as err:
            raise SystemExit(f"--tasks {task}: the probe runs a reaching task's batched torch path ({err})") from None
    check_reportable(cfg.out.parent, cfg.allow_dirty)
    check_own_table(cfg.out, FIELDS)  # before anything is computed: the table it would merge into
    made_by = dict(device=device_name("cpu"), commit=git_commit())
    rows = []
    for task in cfg.tasks:
        for policy in (*BASELINES, *cfg.algos):
            agent_config = None if policy in BASELINES else getattr(cfg, CONFIG_FIELDS[config_type(policy)])
            batches = [closest_approaches(task, policy, cfg.episodes, seed, agent_config) for seed in seeds]
            closest = torch.cat([c for c, _ in batches]).tolist()
            shares = {f"share_within_{name}": round(sum(c < bound for c in closest) / len(closest), 4)
                      for name, bound in (("0.2", 0.2), ("0.1", 0.1), ("success", PlanarReachEnv.success_threshold))}
            row = dict(task=task, policy=policy, settings=settings_of(agent_config),
                       episodes=len(closest), start_l1_dist=round(batches[0][1], 4),
                       closest_mean=round(statistics.mean(closest), 4),
                       closest_p10=round(statistics.quantiles(closest, n=10, method="inclusive")[0], 4)
                       if len(closest) > 1 else round(closest[0], 4),
                       closest_min=round(min(closest), 4), **shares, agent_seeds=cfg.seeds, **made_by)
            rows.append(row)
            print(f"{task} {policy:<18} closest {row['closest_mean']:.3f} m (p10 {row['closest_p10']:.3f}, min "
                  f"{row['closest_min']:.3f}); within 0.2 m {row['share_within_0.2']:.0%}, "
                  f"0.1 m {row['share_within_0.1']:.0%}", flush=True)
    computed = {row_key(r) for r in rows}
    kept = [r for r in read_csv(cfg.out, missing_ok=True) if row_key(r) not in computed]
    # per task: the baselines, then the agents (their defaults first); a policy of another version last
    order = [*BASELINES, *get_args(AlgoName)]
    rank = {policy: i for i, policy in enumerate(order)}
    atomic_write_csv(cfg.out, sorted(kept + rows, key=lambda r: (r["task"], rank.get(r["policy"], len(order)),
                                                                 r["settings"] != "defaults", r["settings"])), FIELDS)
    print(f"wrote {cfg.out} ({len(rows)} rows computed, {len(kept)} kept)")
    return rows


@command
def main() -> None:
    probe(tyro.cli(ProbeConfig))


if __name__ == "__main__":
    main()
