"""DQN (Mnih et al. 2015) and Duel DQN (Wang et al. 2016), docs/method.md §4.

Global replay memory of every sample (n-step transitions, n = 1 by default), ε-greedy with a
linear schedule, ``replay_ratio`` gradient steps per observed transition from the
``learning_starts``-th on (a batch of k transitions from k parallel envs gets k times as many,
so the schedule does not depend on num_envs), θ⁻ = θ every ``target_update_interval``
gradient steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .base import Agent, AgentConfig, LossKind, each_head, require
from .memory import ReplayMemory, Transitions
from .networks import build_network
from .policies import epsilon_greedy, epsilon_greedy_probs, linear_schedule


@dataclass
class ReplayConfig(AgentConfig):
    """The DQN family's schedule. Nature DQN's numbers are for 50 M frames; these are scaled to
    a budget of ≈ 2100 samples (14 iterations · 150) and so ≈ 2000 gradient steps."""

    loss: LossKind = "huber"
    """Nature DQN clips the TD error, i.e. the Huber loss ("mse" or "huber")."""
    learning_starts: int = 150
    """Transitions observed before the first gradient step (one iteration, 5 episodes)."""
    target_update_interval: int = 100
    """C: gradient steps between θ⁻ = θ syncs (≈ 20 syncs in a 2100-sample run)."""
    epsilon_start: float = 1.0
    """ε at the first transition (Nature DQN)."""
    epsilon_end: float = 0.1
    """ε after ``exploration_steps`` transitions and from then on (Nature DQN)."""
    exploration_steps: int = 1000
    """Transitions over which ε decays linearly (about half the budget; Nature: 1 M of 50 M)."""
    n_step: int = 1
    """n of the n-step return R = Σ_{i<n} γ^i·r_{t+i} bootstrapped with γ^n (Nature DQN, M-DQN: 1;
    with M-DQN the Munchausen bonus stays the first step's)."""
    replay_ratio: float = 1.0
    """Gradient steps per observed transition (1: docs/method.md §4's DQN, one step per env step, so
    that the DQN family uses the small budget fully; Nature DQN: 1/4)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self, "learning_starts", self.learning_starts >= 1, ">= 1")
        require(self, "n_step", self.n_step >= 1, ">= 1")
        require(self, "replay_ratio", self.replay_ratio > 0.0, "> 0")
        require(self, "target_update_interval", self.target_update_interval >= 1, ">= 1")
        require(self, "epsilon_start", 0.0 <= self.epsilon_start <= 1.0, "in [0, 1]")
        require(self, "epsilon_end", 0.0 <= self.epsilon_end <= 1.0, "in [0, 1]")
        require(self, "exploration_steps", self.exploration_steps >= 1, ">= 1")
        require(self, "replay_ratio", self.replay_ratio > 0.0, "> 0")


@dataclass
class DQNConfig(ReplayConfig):
    """DQN and Duel DQN (the registry picks the head)."""

    double_dqn: bool = False
    """Double DQN target (van Hasselt et al. 2016): a' chosen by θ, valued by θ⁻. Off: Nature DQN."""


def dqn_target(next_q_target: torch.Tensor, batch: Transitions,
               next_q_online: torch.Tensor | None = None) -> torch.Tensor:
    """y = R + d·max_a' Q(s',a';θ⁻) (Nature DQN), or R + d·Q(s', argmax_a' Q(s',a';θ); θ⁻) when
    ``next_q_online`` is given (double DQN). R, s' and d = γ^k·(1 − terminated) are the memory's
    (k-step return, its last next state and bootstrap discount; one-step: R = r, d = γ, 0 at a
    true terminal)."""
    if next_q_online is None:
        next_value = next_q_target.max(dim=1).values
    else:
        next_value = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True)).squeeze(1)
    return batch.rewards + batch.discount * next_value


class DQNAgent(Agent):
    config_cls = DQNConfig
    config: ReplayConfig

    def build_network(self) -> nn.Module:
        return build_network(self.obs_shape, self.num_actions, "dueling_q" if self.dueling else "plain")

    def build_memory(self) -> ReplayMemory:
        c = self.config
        return ReplayMemory(c.memory_capacity, self.obs_shape, c.gamma, c.n_step, self.device, overwrite=True)

    @property
    def cache_targets(self) -> bool:
        """Targets depend on θ⁻ only (cacheable until the next sync), except double DQN's."""
        return not self.config.double_dqn

    @property
    def online_argmax(self) -> bool:
        """Double DQN picks a' with θ. With C = 1, θ⁻ = θ whenever a target is computed (synced
        after every step), so θ⁻'s own argmax is the same a' and θ's forward pass is skipped."""
        return self.config.double_dqn and self.config.target_update_interval > 1

    def teaching_signal(self, batch: Transitions) -> torch.Tensor:
        with torch.no_grad():
            next_q = self.target_net(batch.next_obs)
            next_online = self.net(batch.next_obs) if self.online_argmax else None
        return each_head(lambda q, online, b: dqn_target(q, b, online), next_q, next_online, batch)

    @property
    def epsilon(self) -> float:
        c = self.config
        return linear_schedule(c.epsilon_start, c.epsilon_end, c.exploration_steps, self.env_steps)

    def explore(self, q: torch.Tensor) -> torch.Tensor:
        """ε-greedy with the current ε."""
        return epsilon_greedy(q, self.epsilon, self.generator)

    def behaviour_probs(self, q: torch.Tensor) -> torch.Tensor:
        return epsilon_greedy_probs(q, self.epsilon)

    def state_value(self, q: torch.Tensor) -> torch.Tensor:
        return q.max(dim=1).values  # max_a Q(s, a)

    def on_step_end(self) -> None:
        # After t observed transitions, floor(replay_ratio·(t − learning_starts + 1)) steps are due
        # (ratio 1: gradient step g once transition learning_starts + g − 1 is in).
        started = max(0, self.env_steps - self.config.learning_starts + 1)
        for _ in range(math.floor(self.config.replay_ratio * started) - self.gradient_steps):
            self.fit_minibatch(self.cache_targets)
            if self.gradient_steps % self.config.target_update_interval == 0:
                self.sync_target()

    def stats(self) -> dict[str, float]:
        return {**super().stats(), "epsilon": self.epsilon}


class DuelDQNAgent(DQNAgent):
    """DQN with the dueling head Q = V + A − mean_a A."""

    dueling = True
