"""Learner throughput: gradient steps/s of each agent's update against its network's "roof".

The roof is a bare forward + backward + optimiser step (the agent's: RMSprop, or Adam for DrQ)
of a copy of the same network on a fixed 84×84 uint8 batch, timed in the same run, interleaved
with the agent's repeats, and every round of repeats times every algo in turn, so that load from
other processes hits roofs and agents of all algos alike. The agent's number
includes everything its update does: minibatch sampling and gathering from memory, augmentation
(drq, duel_ddpp_aug), teaching signals with θ⁻ (cached per sample until the next sync, except
for augmented minibatches), target syncs (every step for drq). DQN-family agents are timed over
``steps`` training steps of ``observe`` (one transition) + ``on_step_end`` (with C = 100 that
includes a sync and a full refill of the target cache per 100 steps); DDPP agents over one
sub-problem of exactly ``steps`` gradient steps
(``on_episode_end`` with N = 1, min_steps = max_steps = steps). The memory holds
``memory_samples`` random transitions (450 = E·150, a full local memory of the reaching task).
"""

from __future__ import annotations

import copy
import statistics
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch

from ddpp_bench.choices import TorchDevice
from ddpp_bench.agents import REGISTRY, AlgoName, DDPPConfig, config_type, make_agent
from ddpp_bench.agents.base import Agent, make_optimizer, regression_loss
from ddpp_bench.io import atomic_write_csv, check_replaceable, git_commit
from ddpp_bench.machine import device_name


RoofVariant = Literal["compiled", "bf16"]


@dataclass
class LearnerBenchConfig:
    algos: list[AlgoName] = field(default_factory=lambda: list(REGISTRY))
    """Agents to time."""
    batch_size: int = 32
    """Minibatch size of every update (agent and roof)."""
    steps: int = 100
    """Gradient steps per timed repeat (DDPP: the length of the timed sub-problem)."""
    repeats: int = 5
    """Timed repeats per agent (after one untimed warm-up); the median is reported."""
    device: TorchDevice = "auto"
    """"auto" (cuda if available, else cpu), "cpu" or "cuda"."""
    out_dir: str = "runs/bench"
    """The CSV goes to <out_dir>/learner_<device>.csv."""
    channels: int = 1
    """Image channels: 1 (grayscale, reaching) or 3 (RGB, cloth)."""
    num_actions: int = 30
    """Network outputs (30 = 6-DOF reaching)."""
    memory_samples: int = 450
    """Random transitions in the agent's memory while it is timed."""
    threads: int = 1
    """torch CPU threads; 0 leaves torch's default."""
    roof_variants: list[RoofVariant] = field(default_factory=list)
    """Also time these variants of the roof, to record whether they pay on the device:
    "compiled" (its network compiled, nn.Module.compile, i.e. torch.compile), "bf16" (its
    forward pass under bfloat16 autocast, the loss in float32: AMX / tensor-core matmuls).
    Writes learner_<device>_<variants>.csv with <variant>_roof_steps_per_s and
    <variant>_over_eager (the median of the per-round ratios to the plain roof)."""

    def __post_init__(self) -> None:
        if self.threads < 0:
            raise ValueError(f"LearnerBenchConfig.threads={self.threads}: must be >= 0 (0: torch's default)")
        if self.channels not in (1, 3):
            raise ValueError(f"LearnerBenchConfig.channels={self.channels}: must be 1 (grayscale) or 3 (RGB)")
        for name in ("batch_size", "steps", "repeats", "memory_samples", "num_actions"):
            if getattr(self, name) < 1:
                raise ValueError(f"LearnerBenchConfig.{name}={getattr(self, name)}: must be >= 1")
        if not self.algos:
            raise ValueError("LearnerBenchConfig.algos: name at least one agent")
        if len(set(self.roof_variants)) < len(self.roof_variants):
            raise ValueError(f"LearnerBenchConfig.roof_variants={self.roof_variants}: name each variant once")
        for algo in self.algos:
            config_type(algo)  # raises on an unknown algo


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _filled_agent(algo: str, cfg: LearnerBenchConfig, device: torch.device) -> Agent:
    ctype = config_type(algo)
    overrides: dict = {"batch_size": cfg.batch_size}
    if issubclass(ctype, DDPPConfig):
        overrides |= {"num_subproblems": 1, "min_steps": cfg.steps, "max_steps": cfg.steps}
    else:
        overrides |= {"learning_starts": cfg.memory_samples}  # updates start once the memory is filled
    agent = make_agent(algo, (cfg.channels, 84, 84), cfg.num_actions, ctype(**overrides), device, seed=0)
    g = torch.Generator().manual_seed(0)
    for start in range(0, cfg.memory_samples, 30):  # episodes of 30 steps, one env
        episode = _random_transitions(cfg.channels, cfg.num_actions, min(30, cfg.memory_samples - start), g)
        for t in range(len(episode[0])):
            agent.observe(*(x[t:t + 1] for x in episode))
    return agent


def _random_transitions(channels: int, num_actions: int, n: int, g: torch.Generator) -> tuple:
    """n consecutive transitions of an episode that ends (truncated) at the last."""
    obs = torch.randint(0, 256, (n + 1, channels, 84, 84), dtype=torch.uint8, generator=g)
    return (obs[:-1], torch.randint(num_actions, (n,), generator=g), -0.05 - 0.25 * torch.rand(n, generator=g),
            obs[1:], torch.zeros(n, dtype=torch.bool), torch.arange(n) == n - 1)


def _time_agent(agent: Agent, steps: int) -> float:
    """Gradient steps per second of the agent's own update."""
    before = agent.gradient_steps
    one = _random_transitions(agent.obs_shape[0], agent.num_actions, 1, torch.Generator().manual_seed(2))
    _sync(agent.device)
    start = time.perf_counter()
    if isinstance(agent.config, DDPPConfig):
        agent.on_episode_end(1)
    else:  # as in training: each step stores a transition, which makes one gradient step due
        for _ in range(steps):
            agent.observe(*one)
            agent.on_step_end()
    _sync(agent.device)
    return (agent.gradient_steps - before) / (time.perf_counter() - start)


class _Roof:
    """forward + backward + optimiser step of a copy of the agent's network, nothing else."""

    def __init__(self, agent: Agent, batch_size: int, variant: RoofVariant | None = None):
        g = torch.Generator().manual_seed(1)
        self.net = copy.deepcopy(agent.net)
        if variant == "compiled":
            self.net.compile()
        self.bf16 = variant == "bf16"
        self.optimizer = make_optimizer(self.net.parameters(), agent.config)
        self.loss = agent.config.loss
        self.obs = torch.randint(0, 256, (batch_size, *agent.obs_shape), dtype=torch.uint8, generator=g).to(agent.device)
        self.actions = torch.randint(agent.num_actions, (batch_size, 1), generator=g).to(agent.device)
        self.y = torch.randn(batch_size, generator=g).to(agent.device)
        self.device = agent.device

    def time(self, steps: int) -> float:
        _sync(self.device)
        start = time.perf_counter()
        for _ in range(steps):
            with torch.autocast(self.device.type, torch.bfloat16) if self.bf16 else nullcontext():
                pred = self.net(self.obs).gather(1, self.actions).squeeze(1)
            loss = regression_loss(pred.float(), self.y, self.loss)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            loss.item()
        _sync(self.device)
        return steps / (time.perf_counter() - start)


def main(cfg: LearnerBenchConfig) -> None:
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = torch.device(("cuda" if torch.cuda.is_available() else "cpu") if cfg.device == "auto" else cfg.device)
    path = Path(cfg.out_dir) / f"learner_{'_'.join([device.type, *cfg.roof_variants])}.csv"
    check_replaceable(path, [dict(algo=algo) for algo in cfg.algos], ("algo",))
    agents = {algo: _filled_agent(algo, cfg, device) for algo in cfg.algos}
    roofs = {algo: _Roof(agent, cfg.batch_size) for algo, agent in agents.items()}
    variants = {algo: [_Roof(agent, cfg.batch_size, v) for v in cfg.roof_variants] for algo, agent in agents.items()}

    def repeat(algo: str) -> list[float]:
        """One timed repeat of ``algo``: roof, agent and each roof variant's steps/s."""
        return ([roofs[algo].time(cfg.steps), _time_agent(agents[algo], cfg.steps)]
                + [roof.time(cfg.steps) for roof in variants[algo]])

    for algo in cfg.algos:  # warm-up (and compilation)
        repeat(algo)
    # Every round times every algo in turn, so that load from other processes hits all algos
    # alike and agents can be compared with each other (drq against duel_dqn), not only to a roof.
    samples: dict[str, list[list[float]]] = {algo: [] for algo in cfg.algos}
    for _ in range(cfg.repeats):
        for algo in cfg.algos:
            samples[algo].append(repeat(algo))
    rows = []
    for algo in cfg.algos:
        agents[algo].check_finite()
        roof_rates, agent_rates, *variant_rates = zip(*samples[algo])
        roof_rate, agent_rate = statistics.median(roof_rates), statistics.median(agent_rates)
        rows.append({"algo": algo, "device": device.type, "hardware": device_name(device), "threads": torch.get_num_threads(),
                     "channels": cfg.channels, "num_actions": cfg.num_actions, "batch_size": cfg.batch_size,
                     "steps": cfg.steps, "repeats": cfg.repeats, "memory_samples": cfg.memory_samples,
                     "agent_steps_per_s": round(agent_rate, 2), "roof_steps_per_s": round(roof_rate, 2),
                     "roof_over_agent": round(roof_rate / agent_rate, 3)})
        for variant, rates in zip(cfg.roof_variants, variant_rates):
            rows[-1] |= {f"{variant}_roof_steps_per_s": round(statistics.median(rates), 2),
                         f"{variant}_over_eager": round(statistics.median(v / e for v, e in zip(rates, roof_rates)), 3)}
        rows[-1]["commit"] = git_commit()
        r = rows[-1]
        print(f"{algo:13s} agent {r['agent_steps_per_s']:9.1f} steps/s   roof {r['roof_steps_per_s']:9.1f} steps/s"
              f"   roof/agent {r['roof_over_agent']:.2f}"
              + "".join(f"   {v} roof {r[f'{v}_roof_steps_per_s']:.1f} steps/s ({r[f'{v}_over_eager']:.2f}x)"
                        for v in cfg.roof_variants), flush=True)

    atomic_write_csv(path, rows, list(rows[0]))
    print(f"wrote {path}")
