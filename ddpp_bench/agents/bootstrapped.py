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

from dataclasses import dataclass

import torch
from torch import nn

from .base import AgentConfig, require
from .ddpp import DDPPAgent, DDPPConfig
from .dqn import DQNAgent, DQNConfig
from .memory import LocalMemory, ReplayMemory
from .networks import EnsembleNetwork


@dataclass
class EnsembleConfig(AgentConfig):
    """The ensemble's settings (none are the paper's: it has no ensemble)."""

    heads: int = 10
    """K, heads on the shared body (Osband et al. 2016: 10)."""
    prior_scale: float = 10.0
    """β, the weight of each head's frozen random prior (Osband et al. 2018); 0: no priors. A
    freshly initialised head's outputs spread by a few hundredths, so β ≈ 10 makes the priors
    differ by tenths: comparable with a step's reward, and with 1/η for DDPP's softmax."""
    mask_prob: float = 0.5
    """p of each head's Bernoulli bootstrap mask on a transition (Osband et al. 2016 use 0.5
    and report 1.0, every head on all data, about as good on Atari)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self, "heads", self.heads >= 1, ">= 1")
        require(self, "prior_scale", self.prior_scale >= 0.0, ">= 0")
        require(self, "mask_prob", 0.0 < self.mask_prob <= 1.0, "in (0, 1]")


@dataclass
class BootstrappedDDPPConfig(DDPPConfig, EnsembleConfig):
    """DDPP's settings and the ensemble's."""

    mask_prob: float = 1.0
    """p of the bootstrap masks: 1, every head on all data. DDPP's local memory holds only E
    iterations, and halving it per head starved the heads on the deep-exploration chain of
    tests/test_deep_exploration.py."""


@dataclass
class BootstrappedDQNConfig(DQNConfig, EnsembleConfig):
    """DQN's settings and the ensemble's; the sampled head acts greedily (Osband et al.)."""

    epsilon_start: float = 0.0
    """ε at the first transition: 0, the sampled head alone explores (> 0 adds ε-greedy)."""
    epsilon_end: float = 0.0
    """ε after ``exploration_steps`` transitions."""


@dataclass
class BootstrappedDDPPRNDConfig(BootstrappedDDPPConfig):
    """Bootstrapped DDPP with RND's bonus on."""

    rnd_weight: float = 0.1
    """Weight of RND's bonus (RMS 1) beside rewards of ≈ −0.3 to −0.6 per reaching step."""


@dataclass
class BootstrappedDQNRNDConfig(BootstrappedDQNConfig):
    """Bootstrapped DQN with RND's bonus on."""

    rnd_weight: float = 0.1
    """Weight of RND's bonus (RMS 1) beside rewards of ≈ −0.3 to −0.6 per reaching step."""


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

    def on_episode_end(self, num_episodes: int = 1) -> None:
        super().on_episode_end(num_episodes)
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
