"""Agents behind one interface (:class:`base.Agent`), and the registry the runner uses.

    agent = make_agent("duel_ddpp", obs_shape=(1, 84, 84), num_actions=30, config=DDPPConfig())

Importing the package loads only the configs (configs.py, free of torch), so that the CLIs parse
and print ``--help`` quickly; an agent's module, and torch with it, loads when it is first built.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .configs import (REGISTRY, AgentConfig, AgentEntry, AlgoName, AugDDPPConfig, BootstrappedDDPPConfig, BootstrappedDDPPRNDConfig,
                      BootstrappedDQNConfig, BootstrappedDQNRNDConfig, DDPPConfig, DQNConfig, DrQConfig, MDQNConfig,
                      check_algo)

if TYPE_CHECKING:
    import torch

    from .base import Agent

def agent_class(name: str) -> type[Agent]:
    """The agent class of algorithm ``name`` (its module is imported now): "module.Class" in this
    package, or "package.module:Class" anywhere."""
    where = REGISTRY[check_algo(name)].agent
    module, cls = where.split(":") if ":" in where else (f"{__name__}.{where.split('.')[0]}", where.split(".")[1])
    return getattr(importlib.import_module(module), cls)


def config_type(name: str) -> type[AgentConfig]:
    """The config dataclass of algorithm ``name`` (DQNConfig, DDPPConfig, ...)."""
    return REGISTRY[check_algo(name)].config


def make_agent(name: str, obs_shape: tuple[int, int, int], num_actions: int, config: AgentConfig | None = None,
               device: torch.device | str = "cpu", seed: int = 0) -> Agent:
    """Build agent ``name``; ``config=None`` uses the defaults of ``config_type(name)``."""
    return agent_class(name)(obs_shape, num_actions, config, device, seed)


__all__ = ["REGISTRY", "AgentEntry", "AlgoName", "AgentConfig", "AugDDPPConfig", "BootstrappedDDPPConfig", "BootstrappedDDPPRNDConfig",
           "BootstrappedDQNConfig", "BootstrappedDQNRNDConfig", "DDPPConfig", "DQNConfig", "DrQConfig", "MDQNConfig",
           "agent_class", "check_algo", "config_type", "make_agent"]
