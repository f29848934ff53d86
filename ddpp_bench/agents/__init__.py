"""Agents behind one interface (:class:`Agent`), and the registry the runner uses.

    agent = make_agent("duel_ddpp", obs_shape=(1, 84, 84), num_actions=30, config=DDPPConfig())
"""

from __future__ import annotations

from typing import Literal, get_args

import torch

from ddpp_bench.choices import check_choice

from .base import Agent, AgentConfig, DivergenceError
from .bootstrapped import (BootstrappedDDPPAgent, BootstrappedDDPPConfig, BootstrappedDDPPRNDAgent,
                           BootstrappedDDPPRNDConfig, BootstrappedDQNAgent, BootstrappedDQNConfig,
                           BootstrappedDQNRNDAgent, BootstrappedDQNRNDConfig)
from .ddpp import DDPPAgent, DDPPConfig, DuelDDPPAgent
from .dqn import DQNAgent, DQNConfig, DuelDQNAgent
from .drq import AugDDPPConfig, DrQAgent, DrQConfig, DuelDDPPAugAgent
from .mdqn import MDQNAgent, MDQNConfig

AlgoName = Literal["dqn", "duel_dqn", "ddpp", "duel_ddpp", "mdqn", "drq", "duel_ddpp_aug", "bootstrapped_ddpp",
                   "bootstrapped_dqn", "bootstrapped_ddpp_rnd", "bootstrapped_dqn_rnd"]
AGENTS: dict[AlgoName, type[Agent]] = {
    "dqn": DQNAgent,
    "duel_dqn": DuelDQNAgent,
    "ddpp": DDPPAgent,
    "duel_ddpp": DuelDDPPAgent,
    "mdqn": MDQNAgent,
    "drq": DrQAgent,
    "duel_ddpp_aug": DuelDDPPAugAgent,
    "bootstrapped_ddpp": BootstrappedDDPPAgent,
    "bootstrapped_dqn": BootstrappedDQNAgent,
    "bootstrapped_ddpp_rnd": BootstrappedDDPPRNDAgent,
    "bootstrapped_dqn_rnd": BootstrappedDQNRNDAgent,
}


assert tuple(AGENTS) == get_args(AlgoName)


def _agent_class(name: str) -> type[Agent]:
    return AGENTS[check_choice(name, AlgoName, "algo")]


def config_type(name: str) -> type[AgentConfig]:
    """The config dataclass of algorithm ``name`` (DQNConfig, DDPPConfig, ...)."""
    return _agent_class(name).config_cls


def make_agent(name: str, obs_shape: tuple[int, int, int], num_actions: int, config: AgentConfig | None = None,
               device: torch.device | str = "cpu", seed: int = 0) -> Agent:
    """Build agent ``name``; ``config=None`` uses the defaults of ``config_type(name)``."""
    return _agent_class(name)(obs_shape, num_actions, config, device, seed)


__all__ = ["AGENTS", "Agent", "AlgoName", "AgentConfig", "AugDDPPConfig", "BootstrappedDDPPConfig",
           "BootstrappedDDPPRNDConfig", "BootstrappedDQNConfig", "BootstrappedDQNRNDConfig", "DDPPConfig", "DQNConfig",
           "DivergenceError", "DrQConfig", "MDQNConfig", "config_type", "make_agent"]
