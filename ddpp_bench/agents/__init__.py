"""Agents behind one interface (:class:`base.Agent`), and the registry the runner uses.

    agent = make_agent("duel_ddpp", obs_shape=(1, 84, 84), num_actions=30, config=DDPPConfig())

Importing the package loads only the configs (configs.py, free of torch), so that the CLIs parse
and print ``--help`` quickly; an agent's module, and torch with it, loads when it is first built.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, get_args

from ddpp_bench.choices import check_choice

from .configs import (CONFIGS, AgentConfig, AlgoName, AugDDPPConfig, BootstrappedDDPPConfig, BootstrappedDDPPRNDConfig,
                      BootstrappedDQNConfig, BootstrappedDQNRNDConfig, DDPPConfig, DQNConfig, DrQConfig, MDQNConfig)

if TYPE_CHECKING:
    import torch

    from .base import Agent

# algorithm -> "module.Class" of its agent in this package
AGENTS: dict[AlgoName, str] = {
    "dqn": "dqn.DQNAgent",
    "duel_dqn": "dqn.DuelDQNAgent",
    "ddpp": "ddpp.DDPPAgent",
    "duel_ddpp": "ddpp.DuelDDPPAgent",
    "mdqn": "mdqn.MDQNAgent",
    "drq": "drq.DrQAgent",
    "duel_ddpp_aug": "drq.DuelDDPPAugAgent",
    "bootstrapped_ddpp": "bootstrapped.BootstrappedDDPPAgent",
    "bootstrapped_dqn": "bootstrapped.BootstrappedDQNAgent",
    "bootstrapped_ddpp_rnd": "bootstrapped.BootstrappedDDPPRNDAgent",
    "bootstrapped_dqn_rnd": "bootstrapped.BootstrappedDQNRNDAgent",
}


assert tuple(AGENTS) == get_args(AlgoName) == tuple(CONFIGS)


def agent_class(name: str) -> type[Agent]:
    """The agent class of algorithm ``name`` (its module is imported now)."""
    module, cls = AGENTS[check_choice(name, AlgoName, "algo")].split(".")
    return getattr(importlib.import_module(f"{__name__}.{module}"), cls)


def config_type(name: str) -> type[AgentConfig]:
    """The config dataclass of algorithm ``name`` (DQNConfig, DDPPConfig, ...)."""
    return CONFIGS[check_choice(name, AlgoName, "algo")]


def make_agent(name: str, obs_shape: tuple[int, int, int], num_actions: int, config: AgentConfig | None = None,
               device: torch.device | str = "cpu", seed: int = 0) -> Agent:
    """Build agent ``name``; ``config=None`` uses the defaults of ``config_type(name)``."""
    return agent_class(name)(obs_shape, num_actions, config, device, seed)


__all__ = ["AGENTS", "AlgoName", "AgentConfig", "AugDDPPConfig", "BootstrappedDDPPConfig", "BootstrappedDDPPRNDConfig",
           "BootstrappedDQNConfig", "BootstrappedDQNRNDConfig", "DDPPConfig", "DQNConfig", "DrQConfig", "MDQNConfig",
           "agent_class", "config_type", "make_agent"]
