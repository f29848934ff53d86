"""DQN (Mnih et al. 2015) and Duel DQN (Wang et al. 2016), docs/method.md §4.

Global replay memory of every sample (n-step transitions, n = 1 by default), ε-greedy with a
linear schedule, ``replay_ratio`` gradient steps per observed transition from the
``learning_starts``-th on (a batch of k transitions from k parallel envs gets k times as many,
so the schedule does not depend on num_envs), θ⁻ = θ every ``target_update_interval``
gradient steps.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .base import Agent, each_head
from .configs import DQNConfig
from .memory import ReplayMemory, Transitions
from .networks import build_network
from .policies import epsilon_greedy, epsilon_greedy_probs, linear_schedule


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

    def gradient_steps_due(self) -> int:
        """After t observed transitions, floor(replay_ratio·(t − learning_starts + 1)) steps are
        due in all (ratio 1: gradient step g once transition learning_starts + g − 1 is in)."""
        started = max(0, self.env_steps - self.config.learning_starts + 1)
        return math.floor(self.config.replay_ratio * started) - self.gradient_steps

    def on_step_end(self) -> None:
        for _ in range(self.gradient_steps_due()):
            self.fit_minibatch(self.cache_targets)
            self.after_gradient_step()

    def after_gradient_step(self) -> None:
        """θ⁻ = θ every C gradient steps."""
        if self.gradient_steps % self.config.target_update_interval == 0:
            self.sync_target()

    def stats(self) -> dict[str, float]:
        return {**super().stats(), "epsilon": self.epsilon}


class DuelDQNAgent(DQNAgent):
    """DQN with the dueling head Q = V + A − mean_a A."""

    dueling = True
