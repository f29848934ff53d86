"""The bootstrapped agents and RND: heads that really differ, every head on its base rule, the
head of an episode, RND's bonus (the deep-exploration property: test_deep_exploration.py)."""

import pytest
import torch

from ddpp_bench.agents import BootstrappedDDPPConfig, BootstrappedDQNConfig, DDPPConfig, make_agent
from ddpp_bench.agents.base import action_values, regression_loss
from ddpp_bench.agents.ddpp import dpp_targets, dpp_teaching_signal
from ddpp_bench.agents.dqn import dqn_target
from ddpp_bench.agents.memory import ReplayMemory, Transitions
from ddpp_bench.agents.rnd import RND, RunningMeanStd


def test_masks_differ_per_head_and_come_from_the_memory_s_own_stream():
    memory = ReplayMemory(100, (2,), 0.9, heads=6, mask_prob=0.5, mask_seed=1)
    generator_free = ReplayMemory(100, (2,), 0.9, heads=6, mask_prob=0.5, mask_seed=1)
    for m in (memory, generator_free):
        m.write(torch.zeros(80, 2), torch.zeros(80, dtype=torch.long), torch.zeros(80), torch.zeros(80, 2), torch.ones(80))
    mask = memory.gather(torch.arange(80)).mask
    assert mask.shape == (80, 6) and set(mask.unique().tolist()) == {0.0, 1.0}
    assert 0.35 < mask.mean() < 0.65  # Bernoulli(0.5)
    assert len({tuple(column.tolist()) for column in mask.t()}) == 6  # every head its own mask
    assert torch.equal(mask, generator_free.mask[:80])  # the seed alone fixes them
    everything = ReplayMemory(10, (2,), 0.9, heads=3, mask_prob=1.0)
    everything.write(torch.zeros(4, 2), torch.zeros(4, dtype=torch.long), torch.zeros(4), torch.zeros(4, 2), torch.ones(4))
    assert everything.mask[:4].eq(1.0).all()
    with pytest.raises(ValueError, match="mask_prob"):
        ReplayMemory(10, (2,), 0.9, heads=3, mask_prob=0.0)


def test_masked_loss_is_the_mean_over_kept_pairs():
    pred, target = torch.tensor([[1.0, 2.0], [3.0, 4.0]]), torch.zeros(2, 2)
    mask = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    assert regression_loss(pred, target, "mse", mask).item() == pytest.approx((1 + 16) / 2)
    assert regression_loss(pred, target, "mse").item() == pytest.approx((1 + 4 + 9 + 16) / 4)
    assert torch.equal(action_values(torch.arange(12.0).view(2, 2, 3), torch.tensor([2, 0])),
                       torch.tensor([[2.0, 5.0], [6.0, 9.0]]))


@pytest.mark.parametrize("algo", ["bootstrapped_ddpp", "bootstrapped_dqn"])
def test_priors_are_frozen_heads_differ_and_train(algo):
    cfg = (BootstrappedDDPPConfig if algo == "bootstrapped_ddpp" else BootstrappedDQNConfig)(heads=4, batch_size=8)
    agent = make_agent(algo, (1, 84, 84), 3, cfg, seed=0)
    net = agent.net
    prior = {k: v.clone() for k, v in net.state_dict().items() if k.startswith("prior")}
    assert prior and not any(p.requires_grad for p in net.prior_torso.parameters())
    optimised = {id(p) for group in agent.optimizer.param_groups for p in group["params"]}
    assert not optimised & {id(p) for p in [*net.prior_torso.parameters(), *net.prior_heads.parameters()]}
    obs = torch.randint(0, 256, (16, 1, 84, 84), dtype=torch.uint8)
    out = net(obs)
    assert out.shape == (16, 4, 3)
    assert all(not torch.allclose(out[:, 0], out[:, k]) for k in range(1, 4))  # heads start apart
    for t in range(12):
        agent.observe(obs[t:t + 1], torch.tensor([t % 3]), torch.tensor([-0.5]), obs[t + 1:t + 2],
                      torch.tensor([False]), torch.tensor([t == 11]))
    before = net.heads.weight.clone()
    for _ in range(3):
        agent.fit_minibatch()
    assert not torch.equal(before, net.heads.weight)
    assert all(torch.equal(v, net.state_dict()[k]) for k, v in prior.items())


def test_every_head_gets_its_base_rule_with_its_own_target():
    """Eq. 12 and DQN's target on an ensemble's (B, K, m) output equal the base rule applied to
    each head's (B, m) slice."""
    torch.manual_seed(0)
    B, K, m = 5, 3, 4
    batch = Transitions(torch.zeros(B, 2), torch.randint(m, (B,)), torch.randn(B), torch.zeros(B, 2), torch.rand(B))
    prefs, next_prefs = torch.randn(B, K, m), torch.randn(B, K, m)

    class Fixed(torch.nn.Module):  # θ⁻ that returns prefs for s and next_prefs for s'
        def forward(self, x):
            return torch.cat([prefs, next_prefs])

    cfg = DDPPConfig(eta=0.7)
    y = dpp_targets(Fixed(), batch, cfg)
    assert y.shape == (B, K)
    for k in range(K):
        assert torch.allclose(y[:, k], dpp_teaching_signal(prefs[:, k], next_prefs[:, k], batch, 0.7, "lse"))
    agent = make_agent("bootstrapped_dqn", (2,), m, BootstrappedDQNConfig(heads=K, gamma=0.9, double_dqn=False))
    agent.target_net = lambda x: next_prefs
    q = agent.teaching_signal(batch)
    for k in range(K):
        assert torch.allclose(q[:, k], dqn_target(next_prefs[:, k], batch))


def test_each_episode_follows_one_head_and_greedy_acts_on_the_mean():
    agent = make_agent("bootstrapped_dqn", (3,), 5, BootstrappedDQNConfig(heads=10), seed=2)
    obs = torch.eye(3)
    values = agent.values(obs)
    picked = agent.exploring_values(values, range(3))
    heads = dict(agent.episode_heads)
    assert torch.equal(agent.exploring_values(values, range(3)), picked) and agent.episode_heads == heads
    for row, env in enumerate(range(3)):
        assert torch.equal(picked[row], values[row, heads[env]])
    assert torch.equal(agent.act(obs, explore=False), values.mean(1).argmax(1))
    drawn = set()
    for _ in range(30):  # a new head per episode, uniformly
        agent.on_episode_end(3)
        agent.act(obs, explore=True)
        drawn |= set(agent.episode_heads.values())
    assert len(drawn) == 10
    probs = agent.behaviour_probs(values)
    assert probs.shape == (3, 5) and torch.allclose(probs.sum(1), torch.ones(3))


def test_running_mean_std_merges_batches_exactly():
    data = torch.randn(50, 4) * 3 + 1
    stats = RunningMeanStd((4,), torch.device("cpu"))
    for chunk in data.split([1, 7, 20, 22]):
        stats.update(chunk)
    assert torch.allclose(stats.mean, data.mean(0), atol=1e-5)
    assert torch.allclose(stats.var, data.var(0, unbiased=False), atol=1e-4)


def test_rnd_bonus_falls_on_states_seen_often_and_rises_on_new_ones():
    torch.manual_seed(0)
    rnd = RND((6,), lr=1e-3, device=torch.device("cpu"))
    seen, new = torch.eye(6)[:3], torch.eye(6)[3:]
    first = rnd.bonus(seen).mean().item()
    for _ in range(300):
        rnd.bonus(seen)
    familiar = rnd.bonus(seen).mean().item()
    assert familiar < 0.5 * first
    assert rnd.bonus(new).mean().item() > 3 * familiar


def test_rnd_changes_the_stored_reward_only():
    agent = make_agent("bootstrapped_dqn_rnd", (4,), 2, seed=0)
    plain = make_agent("bootstrapped_dqn", (4,), 2, seed=0)
    assert agent.config.rnd_weight > 0 and plain.rnd is None
    obs = torch.eye(4)[:1]
    for a in (agent, plain):
        a.observe(obs, torch.tensor([1]), torch.tensor([-0.5]), torch.eye(4)[1:2], torch.tensor([True]),
                  torch.tensor([False]))
    assert plain.memory.rewards[0].item() == -0.5
    assert agent.memory.rewards[0].item() > -0.5  # the bonus is positive
    # the same seed gives the same networks and actions: RND's own nets draw outside them
    assert all(torch.equal(a, b) for a, b in zip(agent.net.state_dict().values(), plain.net.state_dict().values()))


def test_a_head_learns_only_from_the_transitions_its_mask_keeps():
    agent = make_agent("bootstrapped_dqn", (4,), 2, BootstrappedDQNConfig(heads=3, batch_size=8, learning_starts=1),
                       seed=0)
    obs = torch.eye(4)
    for t in range(8):
        agent.observe(obs[t % 4:t % 4 + 1], torch.tensor([t % 2]), torch.tensor([1.0]), obs[(t + 1) % 4:(t + 1) % 4 + 1],
                      torch.tensor([False]), torch.tensor([t == 7]))
    agent.memory.mask[:8] = torch.tensor([1.0, 0.0, 1.0])  # head 1 keeps no transition
    before = agent.net.heads.weight.detach().clone()
    for _ in range(3):
        agent.fit_minibatch()
    after = agent.net.heads.weight.detach()
    assert torch.equal(before[1], after[1])  # no gradient reaches a head through a masked pair
    assert not torch.equal(before[0], after[0]) and not torch.equal(before[2], after[2])
