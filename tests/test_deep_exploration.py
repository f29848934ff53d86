"""The property the bootstrapped agents exist for: deep exploration on a chain where dithering
fails (its own file, so that the test runner spreads it over a core of its own)."""

import pytest
import torch

from ddpp_bench.agents import config_type, make_agent


class DeepChain:
    """Osband et al.'s chain: states 0..n−1 as one-hot vectors, start at 0, n steps per
    episode. "right" moves right and costs 0.01/n, "left" moves left for free, and the right
    end pays 1 on every step spent there. Which action is "right" is drawn per state, once (as
    in bsuite's deep sea), so that no constant action, and no network that happens to prefer
    one action everywhere, solves it. Dithering (ε-greedy, a softmax) reaches the end with
    probability ≈ 2^−(n−1) per episode; the cost makes "left" look best until then."""

    num_actions = 2

    def __init__(self, n: int = 10):
        self.n = n
        self.horizon = n
        self.right = torch.randint(2, (n,), generator=torch.Generator().manual_seed(12345)).tolist()

    def reset(self) -> torch.Tensor:
        self.state, self.t = 0, 0
        return torch.eye(self.n)[[self.state]]

    def step(self, action: int):
        right = action == self.right[self.state]
        self.state = min(self.state + 1, self.n - 1) if right else max(self.state - 1, 0)
        self.t += 1
        reward = (1.0 if self.state == self.n - 1 else 0.0) - (0.01 / self.n if right else 0.0)
        return torch.eye(self.n)[[self.state]], reward, self.t >= self.horizon


def chain_episodes_to_solve(algo: str, seed: int, episodes: int, n: int = 10, **settings) -> int | None:
    """Train on the chain; the first episode after which the greedy policy reaches the end, or None."""
    env = DeepChain(n)
    common = dict(gamma=0.99, lr=1e-3, batch_size=32)
    if "ddpp" in algo:
        extra = dict(eta=5.0, min_steps=5, max_steps=20, threshold=1e-3, memory_iterations=3)
    else:
        extra = dict(learning_starts=32, target_update_interval=25, exploration_steps=10 * episodes // 2)
    if "bootstrapped" in algo:  # every head on all data: the priors alone make them differ
        extra |= dict(heads=10, prior_scale=3.0, mask_prob=1.0)
    agent = make_agent(algo, (n,), 2, config_type(algo)(**(common | extra | settings)), seed=seed)
    for episode in range(episodes):
        obs, done = env.reset(), False
        while not done:
            action = int(agent.act(obs, explore=True)[0])
            next_obs, reward, truncated = env.step(action)
            agent.observe(obs, torch.tensor([action]), torch.tensor([reward]), next_obs, torch.tensor([False]),
                          torch.tensor([truncated]))
            agent.on_step_end()
            obs, done = next_obs, truncated
        agent.on_episode_end(1)
        if (episode + 1) % 5 == 0:
            agent.on_iteration_end()
        if (episode + 1) % 10 == 0:
            obs, total = env.reset(), 0.0
            for _ in range(env.horizon):
                obs, reward, _ = env.step(int(agent.act(obs, explore=False)[0]))
                total += reward
            if total > 0.5:
                return episode + 1
    return None


# On one torch thread (conftest.py): another count sums floats in another order, and so takes
# other trajectories.
SEEDS = range(6)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dqn", "ddpp", "bootstrapped_dqn", "bootstrapped_ddpp"])
def test_deep_exploration_on_the_chain(algo):
    """Within 150 episodes, ε-greedy DQN and DDPP's softmax fail on most of 6 seeds; the
    bootstrapped agents, each episode on one head with its random prior, succeed on most."""
    solved = [chain_episodes_to_solve(algo, seed, episodes=150) for seed in SEEDS]
    count = sum(s is not None for s in solved)
    if algo.startswith("bootstrapped"):
        assert count >= 4, solved
    else:
        assert count <= 2, solved
