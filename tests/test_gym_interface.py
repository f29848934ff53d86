"""Standard interfaces: gymnasium's vector-env attributes on make_env's envs, and the single-env
gymnasium view that other libraries' code takes unchanged (gymnasium's env checker, and
Stable-Baselines3's DQN trained through it)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ddpp_bench.envs import GymTaskEnv, make_env


def test_vector_env_attributes_match_reset_and_step():
    env = make_env("PlanarReach6-v1", num_envs=2, seed=0, sim_backend="cpu", num_workers=0)
    try:
        assert env.num_envs == 2
        assert env.single_observation_space == gym.spaces.Box(0, 255, (1, 84, 84), np.uint8)
        assert env.single_action_space == gym.spaces.Discrete(30)
        assert env.observation_space == gym.spaces.Box(0, 255, (2, 1, 84, 84), np.uint8)
        assert env.action_space == gym.spaces.MultiDiscrete([30, 30])
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs.numpy())
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs.numpy())
        assert reward.shape == terminated.shape == truncated.shape == (env.num_envs,)
    finally:
        env.close()


@pytest.mark.slow
def test_single_env_view_passes_gymnasium_env_checker():
    env = gym.make("ddpp_bench/PlanarReach6-v1", sim_backend="cpu")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's soft findings are warnings: fail on them
        check_env(env.unwrapped)  # with a spec: also render_mode="rgb_array" and closing twice
    batched = env.unwrapped.env  # the make_env env underneath, num_envs = 1
    assert batched.observation_space.shape == (1, 1, 84, 84) and batched.action_space == gym.spaces.MultiDiscrete([30])
    obs, info = env.reset(seed=3)
    assert isinstance(obs, np.ndarray) and obs.shape == (1, 84, 84) and isinstance(info["l1_dist"], float)
    env.close()


@pytest.mark.slow
def test_stable_baselines3_dqn_trains_through_the_single_env_view():
    from stable_baselines3 import DQN

    env = GymTaskEnv("PlanarReach6-v1", seed=0, sim_backend="cpu")
    model = DQN("CnnPolicy", env, buffer_size=500, learning_starts=100, train_freq=4, seed=0, device="cpu")
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300 and model._n_updates == (300 - 100) // 4
    assert len(model.ep_info_buffer) == 300 // 30  # 30-step episodes, truncated
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert env.action_space.contains(int(action))
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["PlanarReach6-v1", "FlipCloth-v0"])
def test_maniskill_vector_env_wraps_every_task(task):
    """ManiSkill's own vector wrapper (its PPO baseline's), with sampled actions."""
    from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

    env = ManiSkillVectorEnv(gym.make(task, num_envs=1, obs_mode="rgb", render_backend="cpu"), auto_reset=True,
                             ignore_terminations=True)
    env.reset(seed=0)
    env.action_space.seed(0)
    _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert reward.shape == terminated.shape == truncated.shape == (1,)
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["PlanarReach6-v1", "FlipCloth-v0"])
def test_record_episode_saves_trajectories_of_sampled_actions(task, tmp_path):
    """ManiSkill's RecordEpisode, saving the trajectory, with the actions a user samples."""
    import h5py
    from mani_skill.utils.wrappers import RecordEpisode

    env = RecordEpisode(gym.make(task, obs_mode="rgb", render_backend="cpu"), output_dir=str(tmp_path),
                        save_trajectory=True, save_video=False)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(2)]
    for action in actions:
        env.step(action)
    env.close()
    (path,) = tmp_path.glob("*.h5")
    with h5py.File(path) as f:
        assert f["traj_0"]["actions"][:].ravel().tolist() == actions
