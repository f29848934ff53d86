"""Teaching signals against exact references: tabular DPP (Eq. 10), DQN and M-DQN targets
computed by hand, and the Duel DDPP head's identity L_η P(s) = V(s) (Eq. 15)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from ddpp_bench.agents import DDPPConfig, DQNConfig, MDQNConfig, make_agent
from ddpp_bench.agents.configs import ETA_RANGE
from ddpp_bench.agents.ddpp import dpp_step, dpp_teaching_signal, soft_max_operator
from ddpp_bench.agents.dqn import dqn_target
from ddpp_bench.agents.memory import ReplayMemory, Transitions
from ddpp_bench.agents.mdqn import munchausen_target
from ddpp_bench.agents.networks import build_network
from ddpp_bench.agents.policies import sample_softmax, softmax_log_policy

torch.set_num_threads(1)


# --- tabular DPP oracle -------------------------------------------------------------------
def np_operator(p: np.ndarray, eta: float, operator: str) -> np.ndarray:
    if operator == "lse":
        m = p.max(axis=1)
        return m + np.log(np.exp(eta * (p - m[:, None])).sum(axis=1)) / eta
    pi = np.exp(eta * (p - p.max(axis=1, keepdims=True)))
    pi /= pi.sum(axis=1, keepdims=True)
    return (pi * p).sum(axis=1)


def exact_dpp(next_state: np.ndarray, reward: np.ndarray, gamma: float, eta: float, operator: str,
              steps: int) -> np.ndarray:
    """Eq. 10 with a deterministic T, iterated from P_0 = 0 (in float64)."""
    p = np.zeros(reward.shape)
    for _ in range(steps):
        value = np_operator(p, eta, operator)
        p = p - value[:, None] + reward + gamma * value[next_state]
    return p


class Tabular(nn.Module):
    """One-hot state encoder + linear layer: P(s, ·) = W[:, s], W = 0 initially (P_0 = 0)."""

    def __init__(self, num_states: int, num_actions: int):
        super().__init__()
        self.num_states = num_states
        self.linear = nn.Linear(num_states, num_actions, bias=False)
        nn.init.zeros_(self.linear.weight)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.linear(nn.functional.one_hot(obs[:, 0].long(), self.num_states).float())


@pytest.mark.parametrize("operator", ["lse", "boltzmann"])
def test_dpp_step_reproduces_exact_dpp_on_tabular_mdp(operator):
    num_states, num_actions, gamma, eta, k = 6, 3, 0.9, 2.0, 12
    rng = np.random.default_rng(0)
    next_state = rng.integers(num_states, size=(num_states, num_actions))
    reward = -rng.random((num_states, num_actions))
    reference = exact_dpp(next_state, reward, gamma, eta, operator, k)
    assert np.abs(reference - exact_dpp(next_state, reward, gamma, eta, operator, k - 1)).max() > 0.05

    # the full transition set, each (s, a) once
    n = num_states * num_actions
    s, a = np.divmod(np.arange(n), num_actions)
    memory = ReplayMemory(n, (1,), gamma)
    memory.add(torch.as_tensor(s, dtype=torch.uint8)[:, None], torch.as_tensor(a), torch.as_tensor(reward[s, a]),
               torch.as_tensor(next_state[s, a], dtype=torch.uint8)[:, None], torch.zeros(n, dtype=torch.bool),
               torch.zeros(n, dtype=torch.bool))
    net = Tabular(num_states, num_actions)
    target_net = Tabular(num_states, num_actions)
    # minibatch = the whole memory; SGD with lr = n/2 on the mean squared error moves every
    # entry exactly onto its teaching signal, so each sub-problem solves its regression exactly
    optimizer = torch.optim.SGD(net.parameters(), lr=n / 2)
    config = DDPPConfig(gamma=gamma, eta=eta, operator=operator, batch_size=n, threshold=1e-10, ratio=0.5,
                        min_steps=1, max_steps=200, loss="mse")
    generator = torch.Generator().manual_seed(0)
    for _ in range(k):
        result = dpp_step(net, target_net, optimizer, memory, config, generator)
        assert result.converged and result.steps > 1
    learned = net.linear.weight.detach().double().numpy().T
    np.testing.assert_allclose(learned, reference, atol=1e-4, rtol=0)
    assert torch.equal(target_net.linear.weight, net.linear.weight)  # θ⁻ = θ after the sub-problem


def test_dpp_bootstrap_is_weighted_by_the_memory_discount():
    p = torch.tensor([[0.0, 1.0]])
    p_next = torch.tensor([[2.0, 3.0]])
    batch = lambda discount: Transitions(torch.zeros(1, 1), torch.tensor([1]), torch.tensor([-0.5]),
                                         torch.zeros(1, 1), torch.tensor([discount]))
    lse = lambda x: math.log(sum(math.exp(v) for v in x))
    y_boot = dpp_teaching_signal(p, p_next, batch(0.9), 1.0, "lse").item()
    y_term = dpp_teaching_signal(p, p_next, batch(0.0), 1.0, "lse").item()
    assert y_boot == pytest.approx(1.0 - lse([0, 1]) - 0.5 + 0.9 * lse([2, 3]), abs=1e-6)
    assert y_term == pytest.approx(1.0 - lse([0, 1]) - 0.5, abs=1e-6)


# --- DQN / M-DQN targets by hand ----------------------------------------------------------
TERMINATED = torch.tensor([False, True] * 3)


def filled_agent(algo, config, n=6, seed=0):
    agent = make_agent(algo, (1, 84, 84), 4, config, seed=seed)
    g = torch.Generator().manual_seed(1)
    obs = torch.randint(0, 256, (n, 1, 84, 84), dtype=torch.uint8, generator=g)
    next_obs = torch.randint(0, 256, (n, 1, 84, 84), dtype=torch.uint8, generator=g)
    agent.observe(obs, torch.randint(4, (n,), generator=g), -torch.rand(n, generator=g), next_obs,
                  TERMINATED[:n], torch.tensor([True, False] * (n // 2)))
    # make θ and θ⁻ differ, so that a target computed with the wrong network fails
    with torch.no_grad():
        for p in agent.net.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    return agent, agent.memory.gather(torch.arange(n))


def test_dqn_target_by_hand():
    next_q = torch.tensor([[1.0, 3.0], [2.0, 0.0]])
    batch = Transitions(torch.zeros(2, 1), torch.tensor([0, 1]), torch.tensor([0.5, -1.0]), torch.zeros(2, 1),
                        torch.tensor([0.9, 0.0]))  # discounts: γ = 0.9, a terminal
    assert dqn_target(next_q, batch).tolist() == pytest.approx([0.5 + 0.9 * 3.0, -1.0])
    online = torch.tensor([[5.0, 0.0], [0.0, 1.0]])  # double DQN: online picks a'=0 for the first row
    assert dqn_target(next_q, batch, online).tolist() == pytest.approx([0.5 + 0.9 * 1.0, -1.0])


@pytest.mark.parametrize("double", [False, True])
def test_dqn_agent_target_matches_hand_computation(double):
    agent, batch = filled_agent("dqn", DQNConfig(gamma=0.8, double_dqn=double))
    with torch.no_grad():
        q_next = agent.target_net(batch.next_obs).tolist()
        q_online = agent.net(batch.next_obs).tolist()
    expected = []
    for j in range(len(q_next)):
        a_star = max(range(4), key=lambda a: (q_online if double else q_next)[j][a])
        boot = 0.0 if TERMINATED[j] else 0.8 * q_next[j][a_star]
        expected.append(batch.rewards[j].item() + boot)
    assert agent.teaching_signal(batch).tolist() == pytest.approx(expected, abs=1e-5)


def hand_munchausen(q, q_next, a, r, term, gamma, tau, alpha, l0):
    def log_pi(row):
        z = [v / tau for v in row]
        m = max(z)
        lse = m + math.log(sum(math.exp(v - m) for v in z))
        return [v - lse for v in z]
    munch = alpha * min(0.0, max(l0, tau * log_pi(q)[a]))
    lp = log_pi(q_next)
    soft = sum(math.exp(lp[b]) * (q_next[b] - tau * lp[b]) for b in range(len(q_next)))
    return r + munch + (0.0 if term else gamma * soft)


def test_munchausen_target_by_hand():
    q = torch.tensor([[1.0, 1.02, 0.5], [0.0, 0.0, 0.0]])
    q_next = torch.tensor([[0.3, 0.1, 0.2], [1.0, -1.0, 0.0]])
    batch = Transitions(torch.zeros(2, 1), torch.tensor([2, 1]), torch.tensor([-0.2, 0.1]), torch.zeros(2, 1),
                        torch.tensor([0.99, 0.0]))
    y = munchausen_target(q, q_next, batch, 0.03, 0.9, -1.0)
    expected = [hand_munchausen(q[j].tolist(), q_next[j].tolist(), int(batch.actions[j]), batch.rewards[j].item(),
                                j == 1, 0.99, 0.03, 0.9, -1.0) for j in range(2)]
    assert y.tolist() == pytest.approx(expected, abs=1e-5)
    # a far worse action: τ·log π(a|s) ≈ −333 is clipped at l0 = −1, so the term is α·l0 = −0.9
    far = munchausen_target(torch.tensor([[10.0, 0.0]]), torch.zeros(1, 2),
                            Transitions(None, torch.tensor([1]), torch.tensor([0.0]), None, torch.tensor([0.0])),
                            0.03, 0.9, -1.0)
    assert far.item() == pytest.approx(-0.9)


def test_mdqn_agent_target_matches_hand_computation():
    agent, batch = filled_agent("mdqn", MDQNConfig(gamma=0.9, tau=0.5, alpha=0.7, l0=-0.4))
    with torch.no_grad():
        q = agent.target_net(batch.obs).tolist()
        q_next = agent.target_net(batch.next_obs).tolist()
    expected = [hand_munchausen(q[j], q_next[j], int(batch.actions[j]), batch.rewards[j].item(),
                                bool(TERMINATED[j]), 0.9, 0.5, 0.7, -0.4) for j in range(len(q))]
    assert agent.teaching_signal(batch).tolist() == pytest.approx(expected, abs=1e-5)


def test_ddpp_agent_target_uses_target_network():
    agent, batch = filled_agent("ddpp", DDPPConfig(gamma=0.9, eta=3.0))
    with torch.no_grad():
        p, p_next = agent.target_net(batch.obs), agent.target_net(batch.next_obs)
    lse = lambda row: torch.logsumexp(3.0 * row, 0).item() / 3.0
    expected = [p[j, batch.actions[j]].item() - lse(p[j]) + batch.rewards[j].item()
                + (0.0 if TERMINATED[j] else 0.9 * lse(p_next[j])) for j in range(len(p))]
    assert agent.teaching_signal(batch).tolist() == pytest.approx(expected, abs=1e-5)


def test_cached_targets_equal_direct_targets_until_sync():
    agent, batch = filled_agent("mdqn", MDQNConfig())
    slots = torch.arange(len(batch.rewards))
    direct = agent.teaching_signal(batch)
    assert torch.allclose(agent.memory.targets(slots, agent.teaching_signal), direct, atol=1e-6)
    agent.sync_target()  # θ⁻ changes: the cache must not serve the old values
    assert torch.allclose(agent.memory.targets(slots, agent.teaching_signal), agent.teaching_signal(batch), atol=1e-6)
    assert not torch.allclose(agent.teaching_signal(batch), direct, atol=1e-4)


# --- Duel DDPP head and the softmax policy -------------------------------------------------
@pytest.mark.parametrize("eta", [0.3, 1.0, 5.0])
def test_duel_ddpp_lse_of_preferences_is_the_value(eta):
    torch.manual_seed(0)
    net = build_network((1, 84, 84), 7, "dueling_dpp", eta)
    obs = torch.randint(0, 256, (5, 1, 84, 84), dtype=torch.uint8)
    with torch.no_grad():
        features = net[0](obs)
        value = net[1].value(features).squeeze(1)
        prefs = net(obs)
    assert torch.allclose(soft_max_operator(prefs, eta, "lse"), value, atol=1e-5)
    # and π = softmax(η·P) is the advantage stream's softmax: P − V = (1/η)·log π (Eq. 15)
    assert torch.allclose(softmax_log_policy(prefs, eta), eta * (prefs - value[:, None]), atol=1e-4)


def test_duel_ddpp_agent_network_satisfies_eq15():
    agent = make_agent("duel_ddpp", (3, 84, 84), 5, DDPPConfig(eta=2.0))
    obs = torch.randint(0, 256, (3, 3, 84, 84), dtype=torch.uint8)
    with torch.no_grad():
        prefs, value = agent.net(obs), agent.net[1].value(agent.net[0](obs)).squeeze(1)
    assert torch.allclose(soft_max_operator(prefs, 2.0, "lse"), value, atol=1e-5)


@pytest.mark.parametrize("algo", ["ddpp", "duel_ddpp"])
@pytest.mark.parametrize("operator", ["lse", "boltzmann"])
@pytest.mark.parametrize("eta", ETA_RANGE)
def test_ddpp_stays_finite_at_both_ends_of_eta(algo, operator, eta):
    agent, batch = filled_agent(algo, DDPPConfig(eta=eta, operator=operator, batch_size=6))
    assert torch.isfinite(agent.teaching_signal(batch)).all()
    with torch.no_grad():
        prefs = agent.net(batch.obs) * 1e3  # far larger preferences than a reaching run reaches
    probs = softmax_log_policy(prefs, eta).exp()
    assert torch.isfinite(probs).all() and torch.allclose(probs.sum(dim=1), torch.ones(len(probs)))
    assert torch.isfinite(soft_max_operator(prefs, eta, operator)).all()
    for _ in range(3):
        assert math.isfinite(agent.fit_minibatch())
    agent.check_finite()  # raises DivergenceError on a non-finite parameter


@pytest.mark.parametrize("eta", [0.0, 1e-4, 1e4, 1e300])
def test_eta_outside_its_range_is_refused_naming_it(eta):
    with pytest.raises(ValueError, match=r"DDPPConfig.eta=.*must be in \[0.001, 1000\]"):
        DDPPConfig(eta=eta)


@pytest.mark.parametrize("scale", [1e4, -1e4])
def test_softmax_policy_is_finite_at_extreme_preferences(scale):
    prefs = torch.tensor([[scale, -scale, 0.0, scale], [scale, scale, scale, scale]])
    log_pi = softmax_log_policy(prefs, 1.0)
    probs = log_pi.exp()
    assert torch.isfinite(probs).all()
    assert torch.allclose(probs.sum(dim=1), torch.ones(2))
    for op in ("lse", "boltzmann"):
        assert torch.isfinite(soft_max_operator(prefs, 1.0, op)).all()
    actions = sample_softmax(prefs, 1.0, torch.Generator().manual_seed(0))
    assert actions.dtype == torch.int64 and 0 <= actions.min() and actions.max() < 4
    if scale > 0:
        assert actions[0].item() in (0, 3)
