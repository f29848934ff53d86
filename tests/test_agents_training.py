"""End-to-end agent checks on a tiny image task: every agent learns it, and a checkpoint
taken mid-training resumes bit-identically."""

from __future__ import annotations

import dataclasses
import io

import pytest
import torch

from ddpp_bench.agents import REGISTRY, config_type, make_agent

torch.set_num_threads(1)


class ChainEnv:
    """A chain of n states drawn as 84×84 images (state s = bright column band s); the goal is
    the middle state, so the greedy policy must tell the states apart (right on the left half,
    left on the right half, stay at the goal).

    Actions 0 left, 1 stay, 2 right; reward −|next state − goal|/(n//2); fixed-length episodes
    that end by truncation only, like the reaching task. Episodes start in turn at states
    0, 1, …, n−1 (env i of a batch one state further). Optimal mean return over the five
    starts (n = 5): −0.2; any constant action: ≤ −1.4.
    """

    num_actions = 3

    def __init__(self, num_envs: int = 1, n: int = 5, horizon: int = 4):
        self.num_envs, self.n, self.horizon, self.goal = num_envs, n, horizon, n // 2
        width = 84 // n
        self.images = torch.zeros(n, 1, 84, 84, dtype=torch.uint8)
        for s in range(n):
            self.images[s, :, :, s * width:(s + 1) * width] = 255
        self.episodes = 0

    def reset(self) -> torch.Tensor:
        self.state = (self.episodes + torch.arange(self.num_envs)) % self.n
        self.episodes += 1
        self.t = 0
        return self.images[self.state]

    def step(self, actions: torch.Tensor):
        self.state = (self.state + actions - 1).clamp(0, self.n - 1)
        self.t += 1
        reward = -(self.state - self.goal).abs().float() / self.goal
        terminated = torch.zeros(self.num_envs, dtype=torch.bool)
        truncated = torch.full((self.num_envs,), self.t >= self.horizon)
        return self.images[self.state], reward, terminated, truncated


def run_episodes(agent, env: ChainEnv, episodes: int, episodes_per_iteration: int, start_episode: int = 0,
                 record: list | None = None) -> None:
    """The training loop's call order; appends (actions, last_loss) per step to ``record``."""
    for episode in range(start_episode, start_episode + episodes):
        obs, done = env.reset(), False
        while not done:
            actions = agent.act(obs, explore=True)
            next_obs, reward, terminated, truncated = env.step(actions)
            agent.observe(obs, actions, reward, next_obs, terminated, truncated)
            agent.on_step_end()
            if record is not None:
                record.append((actions.tolist(), agent.stats()["last_loss"]))
            obs, done = next_obs, bool(truncated.all())
        agent.on_episode_end(env.num_envs)
        if record is not None:
            record.append(("episode", agent.stats()["last_loss"]))
        if (episode + 1) % episodes_per_iteration == 0:
            agent.on_iteration_end()
        agent.check_finite()


def greedy_return(agent, env: ChainEnv) -> float:
    """Mean greedy return over one episode from every start state."""
    env = ChainEnv(num_envs=env.n, n=env.n, horizon=env.horizon)
    obs, total, done = env.reset(), torch.zeros(env.num_envs), False
    while not done:
        obs, reward, _, truncated = env.step(agent.act(obs, explore=False))
        total += reward
        done = bool(truncated.all())
    return total.mean().item()


def random_return(env: ChainEnv, episodes: int = 100) -> float:
    env = ChainEnv(num_envs=env.n, n=env.n, horizon=env.horizon)
    g = torch.Generator().manual_seed(0)
    returns = []
    for _ in range(episodes):
        obs, total, done = env.reset(), torch.zeros(env.num_envs), False
        while not done:
            obs, reward, _, truncated = env.step(torch.randint(3, (env.num_envs,), generator=g))
            total += reward
            done = bool(truncated.all())
        returns.append(total.mean().item())
    return sum(returns) / len(returns)


# Small, fast settings for the chain (the defaults are sized for the reaching task).
QUICK = dict(batch_size=16, lr=1e-3, gamma=0.9)
LEARN = {
    "dqn": dict(QUICK, learning_starts=12, target_update_interval=25, exploration_steps=90, epsilon_end=0.05),
    "mdqn": dict(QUICK, learning_starts=12, target_update_interval=25, exploration_steps=90, epsilon_end=0.05),
    "ddpp": dict(QUICK, eta=1.0, num_subproblems=1, min_steps=5, max_steps=10, threshold=1e-3),
    # DrQ's own schedule (n-step, C = 1, augmentation, Adam) at the chain's size
    "drq": dict(QUICK, learning_starts=12, exploration_steps=90, epsilon_end=0.05),
    # the augmented regression is noisier: a few more steps per sub-problem
    "duel_ddpp_aug": dict(QUICK, eta=1.0, num_subproblems=1, min_steps=8, max_steps=12, threshold=1e-3),
}
LEARN["duel_dqn"], LEARN["duel_ddpp"] = LEARN["dqn"], LEARN["ddpp"]
# the ensembles' update rules are their base agents' (RND adds a bonus to the stored reward only,
# tested in test_bootstrapped.py); small priors, so that 25 episodes can outweigh them
LEARN["bootstrapped_ddpp"] = dict(LEARN["ddpp"], heads=4, prior_scale=1.0)
LEARN["bootstrapped_dqn"] = dict(LEARN["dqn"], heads=4)
EPISODES = 25


@pytest.mark.slow
@pytest.mark.parametrize("algo", [a for a in REGISTRY if not a.endswith("_rnd")])
def test_agent_learns_chain(algo):
    env = ChainEnv()
    agent = make_agent(algo, (1, 84, 84), env.num_actions, config_type(algo)(**LEARN[algo]), seed=1)
    before = greedy_return(agent, env)
    run_episodes(agent, env, EPISODES, episodes_per_iteration=5)
    after, rand = greedy_return(agent, env), random_return(env)
    assert before < -1.0  # the initial network does not solve the task by chance
    # optimal −0.2, random ≈ −2.4, any constant action ≤ −1.4
    assert after >= -0.5 and after > rand + 1.5, (before, after, rand, agent.stats())


RESUME = {
    "dqn": dict(batch_size=8, learning_starts=4, target_update_interval=7),
    "mdqn": dict(batch_size=8, learning_starts=4, target_update_interval=7, exploration="softmax"),
    "ddpp": dict(batch_size=8, num_subproblems=2, min_steps=2, max_steps=4, memory_iterations=2),
    "drq": dict(batch_size=8, learning_starts=6, n_step=3),  # 2 envs: 3 steps each fill a window
}
RESUME["duel_dqn"], RESUME["duel_ddpp"], RESUME["duel_ddpp_aug"] = RESUME["dqn"], RESUME["ddpp"], RESUME["ddpp"]
RESUME["bootstrapped_ddpp"] = RESUME["bootstrapped_ddpp_rnd"] = dict(RESUME["ddpp"], heads=3)
RESUME["bootstrapped_dqn"] = RESUME["bootstrapped_dqn_rnd"] = dict(RESUME["dqn"], heads=3, epsilon_start=0.5)


@pytest.mark.slow
@pytest.mark.parametrize("algo", list(REGISTRY))
def test_state_dict_resume_is_bit_identical(algo):
    cfg = config_type(algo)(**RESUME[algo])
    env = ChainEnv(num_envs=2, horizon=4)
    agent = make_agent(algo, (1, 84, 84), env.num_actions, cfg, seed=3)
    run_episodes(agent, env, 3, episodes_per_iteration=2)  # checkpoint in the middle of iteration 2
    buffer = io.BytesIO()
    torch.save(agent.state_dict(), buffer)

    env_checkpoint = env.episodes
    uninterrupted: list = []
    run_episodes(agent, env, 3, episodes_per_iteration=2, start_episode=3, record=uninterrupted)

    buffer.seek(0)
    resumed_agent = make_agent(algo, (1, 84, 84), env.num_actions, dataclasses.replace(cfg), seed=99)
    resumed_agent.load_state_dict(torch.load(buffer))
    env.episodes = env_checkpoint
    resumed: list = []
    run_episodes(resumed_agent, env, 3, episodes_per_iteration=2, start_episode=3, record=resumed)

    assert agent.stats()["gradient_steps"] > 0
    assert resumed == uninterrupted
    assert resumed_agent.stats() == agent.stats()
    for a, b in zip(agent.net.state_dict().values(), resumed_agent.net.state_dict().values()):
        assert torch.equal(a, b)
