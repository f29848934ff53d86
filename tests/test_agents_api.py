"""Registry, configs, construction and the interface contract of every agent."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from ddpp_bench.agents import (REGISTRY, AugDDPPConfig, DDPPConfig, DQNConfig, DrQConfig, MDQNConfig, agent_class,
                               config_type, make_agent)
from ddpp_bench.agents.base import DivergenceError

torch.set_num_threads(1)


def test_registry_names_and_config_types():
    assert list(REGISTRY) == ["dqn", "duel_dqn", "ddpp", "duel_ddpp", "mdqn", "drq", "duel_ddpp_aug", "bootstrapped_ddpp",
                            "bootstrapped_dqn", "bootstrapped_ddpp_rnd", "bootstrapped_dqn_rnd"]
    assert config_type("ddpp") is DDPPConfig and config_type("duel_ddpp") is DDPPConfig
    assert config_type("dqn") is DQNConfig and config_type("duel_dqn") is DQNConfig
    assert config_type("mdqn") is MDQNConfig
    assert config_type("drq") is DrQConfig and config_type("duel_ddpp_aug") is AugDDPPConfig
    assert all(agent_class(algo).config_cls is config_type(algo) for algo in REGISTRY)
    with pytest.raises(ValueError, match=r"unknown algo 'x'; valid: dqn, duel_dqn, ddpp, duel_ddpp, mdqn, drq, "
                                         r"duel_ddpp_aug"):
        make_agent("x", (1, 84, 84), 3)
    with pytest.raises(ValueError, match="unknown algo"):
        config_type("ddqn")


def test_registry_sets_the_head():
    assert type(make_agent("ddpp", (1, 84, 84), 3).net[1]).__name__ == "PlainHead"
    head = make_agent("duel_ddpp", (1, 84, 84), 3).net[1]
    assert type(head).__name__ == "DuelingHead" and head.aggregate == "log_softmax"
    assert make_agent("duel_dqn", (1, 84, 84), 3).net[1].aggregate == "mean"
    assert make_agent("drq", (1, 84, 84), 3).net[1].aggregate == "mean"
    assert make_agent("duel_ddpp_aug", (1, 84, 84), 3).net[1].aggregate == "log_softmax"
    assert type(make_agent("drq", (1, 84, 84), 3).optimizer).__name__ == "Adam"
    assert type(make_agent("duel_ddpp_aug", (1, 84, 84), 3).optimizer).__name__ == "RMSprop"


def test_config_fields_are_plain_and_documented_types():
    plain = (int, float, str, bool)
    for cls in (DDPPConfig, DQNConfig, MDQNConfig, DrQConfig, AugDDPPConfig):
        for f in dataclasses.fields(cls):
            value = getattr(cls(), f.name)
            assert isinstance(value, plain), (cls.__name__, f.name)


@pytest.mark.parametrize("cls, field, value", [
    (DDPPConfig, "eta", 0.0), (DDPPConfig, "eta", -1.0), (DDPPConfig, "threshold", 0.0),
    (DDPPConfig, "memory_iterations", 0), (DDPPConfig, "ratio", 1.0), (DDPPConfig, "ratio", -0.1),
    (DDPPConfig, "num_subproblems", 0), (DDPPConfig, "min_steps", 0), (DDPPConfig, "max_steps", 5),
    (DDPPConfig, "operator", "max"), (DDPPConfig, "lr", 0.0), (DDPPConfig, "gamma", 1.0),
    (DDPPConfig, "gamma", -0.5), (DDPPConfig, "batch_size", 0), (DDPPConfig, "loss", "l1"),
    (DDPPConfig, "rms_alpha", 1.0), (DDPPConfig, "rms_eps", 0.0), (DDPPConfig, "memory_capacity", 0),
    (DQNConfig, "lr", -1e-3), (DQNConfig, "target_update_interval", 0), (DQNConfig, "learning_starts", 0),
    (DQNConfig, "epsilon_end", 1.5), (DQNConfig, "epsilon_start", -0.1), (DQNConfig, "exploration_steps", 0),
    (MDQNConfig, "tau", 0.0), (MDQNConfig, "alpha", 1.5), (MDQNConfig, "l0", 0.0),
    (MDQNConfig, "exploration", "boltzmann"), (MDQNConfig, "gamma", 1.2),
    (DQNConfig, "optimizer", "sgd"), (DQNConfig, "adam_eps", 0.0), (DQNConfig, "augment_pad", -1),
    (DQNConfig, "augment_intensity", 0.5), (DQNConfig, "augment_intensity", -0.1), (DQNConfig, "n_step", 0),
    (DQNConfig, "replay_ratio", 0.0), (DrQConfig, "n_step", 0), (DrQConfig, "augment_pad", -4),
    (DrQConfig, "target_update_interval", 0), (AugDDPPConfig, "augment_intensity", 0.7),
])
def test_bad_config_values_raise_naming_the_field(cls, field, value):
    kwargs = {field: value}
    if field == "max_steps":
        kwargs["min_steps"] = 10
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{field}="):
        cls(**kwargs)


def test_wrong_config_type_is_refused():
    with pytest.raises(TypeError, match="DDPPConfig"):
        make_agent("ddpp", (1, 84, 84), 3, DQNConfig())


@pytest.mark.parametrize("algo", list(REGISTRY))
def test_act_contract_and_seeded_construction(algo):
    torch.manual_seed(123)
    expected_global = torch.rand(3)
    torch.manual_seed(123)
    agent = make_agent(algo, (3, 84, 84), 6, seed=5)
    assert torch.equal(torch.rand(3), expected_global)  # construction leaves the global RNG alone
    same = make_agent(algo, (3, 84, 84), 6, seed=5)
    other = make_agent(algo, (3, 84, 84), 6, seed=6)
    p, q, r = (next(a.net.parameters()) for a in (agent, same, other))
    assert torch.equal(p, q) and not torch.equal(p, r)

    obs = torch.randint(0, 256, (4, 3, 84, 84), dtype=torch.uint8)
    for explore in (True, False):
        actions = agent.act(obs, explore)
        assert actions.dtype == torch.int64 and actions.shape == (4,) and actions.device.type == "cpu"
        assert 0 <= actions.min() and actions.max() < 6
    assert torch.equal(agent.act(obs, explore=False), agent.act(obs, explore=False))
    stats = agent.stats()
    for key in ("gradient_steps", "subproblem_cap_hits", "last_loss", "env_steps"):
        assert isinstance(stats[key], float)
    assert math.isnan(stats["last_loss"]) and stats["gradient_steps"] == 0


@pytest.mark.parametrize("algo", list(REGISTRY))
def test_exploration_is_reproducible_from_the_seed(algo):
    obs = torch.randint(0, 256, (16, 1, 84, 84), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    a, b = (make_agent(algo, (1, 84, 84), 5, seed=2) for _ in range(2))
    torch.manual_seed(0)
    first = [a.act(obs, True) for _ in range(3)]
    torch.manual_seed(1)  # the global RNG plays no part
    assert all(torch.equal(x, b.act(obs, True)) for x in first)


@pytest.mark.parametrize("algo", list(REGISTRY))
def test_check_finite_raises_divergence_error(algo):
    agent = make_agent(algo, (1, 84, 84), 3)
    agent.check_finite()
    with torch.no_grad():
        next(agent.net.parameters())[0].fill_(float("nan"))
    with pytest.raises(DivergenceError):
        agent.check_finite()
    assert issubclass(DivergenceError, RuntimeError)


def test_check_finite_catches_a_non_finite_loss():
    agent = make_agent("dqn", (1, 84, 84), 3)
    agent.gradient_steps, agent.last_loss = 1, float("inf")
    with pytest.raises(DivergenceError, match="loss"):
        agent.check_finite()


def test_load_state_dict_refuses_another_config():
    state = make_agent("ddpp", (1, 84, 84), 3, DDPPConfig(eta=1.0)).state_dict()
    with pytest.raises(ValueError, match="config"):
        make_agent("ddpp", (1, 84, 84), 3, DDPPConfig(eta=2.0)).load_state_dict(state)


def test_a_checkpoint_stores_the_target_network_only_where_it_differs():
    agent = make_agent("dqn", (1, 84, 84), 3)
    assert agent.state_dict()["target_net"] is None  # θ⁻ = θ at the start (and after DDPP's every sub-problem)
    with torch.no_grad():
        next(agent.net.parameters()).add_(1.0)
    state = agent.state_dict()
    assert state["target_net"] is not None
    for stored_target in (None, state["target_net"]):
        restored = make_agent("dqn", (1, 84, 84), 3, seed=5)
        restored.load_state_dict({**state, "target_net": stored_target})
        expected = agent.net if stored_target is None else agent.target_net
        assert all(torch.equal(a, b) for a, b in zip(restored.target_net.state_dict().values(),
                                                     expected.state_dict().values()))
