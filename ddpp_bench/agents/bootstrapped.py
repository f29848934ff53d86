"""Bootstrapped DDPP and bootstrapped DQN: deep exploration by an ensemble with randomized
prior functions (Osband, Blundell, Pritzel, Van Roy, NeurIPS 2016; Osband, Aslanides,
Cassirer, NeurIPS 2018), on the base agents' own update rules.

* K heads on one shared body, each with a frozen random prior added (networks.EnsembleNetwork).
* Every stored transition draws a bootstrap mask, Bernoulli(``mask_prob``) per head; a head
  learns only from the transitions its mask keeps (the loss is the mean over kept pairs).
* Each head is updated by its base agent's rule with its own target: DDPP's Eq. 12 on head k's
  P_k(·;θ⁻) in every sub-problem, DQN's y = r + γ·max_a' Q_k(s',a';θ⁻) (base.each_head).
* Acting: at the start of every episode each env draws one head uniformly, and the whole
  episode follows it — DDPP's softmax at η over P_k, DQN's greedy action on Q_k (ε = 0 by
  default). One hypothesis is committed to for an episode instead of dithering per step.
* Greedy evaluation acts on the mean over heads (a vote of K = 10 heads ties often; the mean
  does not), and the diagnosis's value and policy entropy are the heads' averages.
"""

from __future__ import annotations

import torch
from torch import nn

from .configs import (BootstrappedDDPPConfig, BootstrappedDDPPRNDConfig, BootstrappedDQNConfig,
                      BootstrappedDQNRNDConfig, EnsembleConfig)
from .ddpp import DDPPAgent
from .dqn import DQNAgent
from .memory import LocalMemory, ReplayMemory
from .networks import EnsembleNetwork


class Bootstrapped:
    """What an ensemble changes in an agent (a mixin before DDPPAgent or DQNAgent): the network,
    the memory's masks, which head acts, and the averages over heads."""

    config: EnsembleConfig

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.episode_heads: dict[int, int] = {}  # env id -> the head it follows this episode

    def build_network(self) -> nn.Module:
        return EnsembleNetwork(self.obs_shape, self.num_actions, self.config.heads, self.config.prior_scale)

    def memory_masks(self) -> dict:
        c = self.config
        # the masks draw from a stream of their own, seeded from the agent's generator, so that
        # storing samples never moves the generator that acting and minibatches draw from
        return dict(heads=c.heads, mask_prob=c.mask_prob, mask_seed=int(torch.randint(2**62, (1,), generator=self.generator)))

    def greedy_values(self, values: torch.Tensor) -> torch.Tensor:
        return values.mean(dim=1)

    def exploring_values(self, values: torch.Tensor, env_ids) -> torch.Tensor:
        for env in env_ids:
            if env not in self.episode_heads:
                self.episode_heads[env] = int(torch.randint(self.config.heads, (1,), generator=self.generator))
        heads = torch.tensor([self.episode_heads[env] for env in env_ids], device=values.device)
        return values[torch.arange(values.shape[0], device=values.device), heads]

    def end_episodes(self) -> None:
        super().end_episodes()
        self.episode_heads.clear()

    def state_value(self, values: torch.Tensor) -> torch.Tensor:
        """The heads' mean of the base agent's estimate."""
        B, K, m = values.shape
        return super().state_value(values.reshape(B * K, m)).view(B, K).mean(dim=1)

    def behaviour_probs(self, values: torch.Tensor) -> torch.Tensor:
        """The behaviour policy at s marginalised over the uniformly drawn head."""
        B, K, m = values.shape
        return super().behaviour_probs(values.reshape(B * K, m)).view(B, K, m).mean(dim=1)

    def state_dict(self) -> dict:
        return {**super().state_dict(), "episode_heads": dict(self.episode_heads)}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.episode_heads = dict(state["episode_heads"])


class BootstrappedDDPPAgent(Bootstrapped, DDPPAgent):
    config_cls = BootstrappedDDPPConfig
    config: BootstrappedDDPPConfig

    def build_memory(self) -> LocalMemory:
        c = self.config
        return LocalMemory(c.memory_capacity, self.obs_shape, c.gamma, c.memory_iterations, self.device,
                           **self.memory_masks())


class BootstrappedDQNAgent(Bootstrapped, DQNAgent):
    config_cls = BootstrappedDQNConfig
    config: BootstrappedDQNConfig

    def build_memory(self) -> ReplayMemory:
        c = self.config
        return ReplayMemory(c.memory_capacity, self.obs_shape, c.gamma, c.n_step, self.device, overwrite=True,
                            **self.memory_masks())


class BootstrappedDDPPRNDAgent(BootstrappedDDPPAgent):
    config_cls = BootstrappedDDPPRNDConfig


class BootstrappedDQNRNDAgent(BootstrappedDQNAgent):
    config_cls = BootstrappedDQNRNDConfig
