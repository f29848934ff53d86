"""The agent-facing environment factory: every task as a batched env of uint8 image tensors.

``make_env(task_id, num_envs, seed, sim_backend)`` returns an object with

- ``reset(seed=None) -> (obs, info)``: ``obs`` is ``torch.uint8`` of shape (num_envs, C, 84, 84)
  (C = 1 grayscale for the reaching tasks, 3 RGB for FlipCloth), or float32 joint angles
  (num_envs, n) with ``agent_obs="joint_angles"``;
- ``step(actions) -> (obs, reward, terminated, truncated, info)`` for an integer tensor
  (num_envs,); ``reward``/``terminated``/``truncated`` are (num_envs,) tensors and ``info`` holds
  the task's metrics (``ee_pos``, ``l1_dist``, ``success``, ``red_fraction``, ...) as tensors;
- ``act_and_step(policy, obs) -> (actions, step results)``: ``policy(obs[rows], rows)`` per
  block of envs, then the step (the CPU vector env overlaps the two);
- ``num_envs``, ``num_actions``, ``obs_shape``, ``task_id``, ``sim_backend``, ``close()``;
- gymnasium's vector-env attributes ``single_observation_space`` (``Box(0, 255, (C, 84, 84),
  uint8)``), ``single_action_space`` (``Discrete(num_actions)``), ``observation_space`` and
  ``action_space`` (those batched over ``num_envs``).

``GymTaskEnv(task_id)`` (also ``gym.make("ddpp_bench/<task id>")``) is one env of a task as a
plain single-env gymnasium env of numpy values, for other libraries' agents (Stable-Baselines3,
CleanRL-style scripts).

``sim_backend="gpu"`` runs all envs in one ManiSkill process (batched on CUDA:
``ddpp_bench.task_env.ManiSkillTaskEnv``). ManiSkill's CPU backend simulates one env per scene,
so ``num_envs > 1`` on CPU splits the envs into shares: one stepped in this process, the others
in ``num_workers`` spawn-context worker processes (default: one per remaining core; see
``ddpp_bench.cpu_vector_env``). ``"auto"`` picks the GPU for many envs where CUDA and PhysX's
GPU library are present (``ddpp_bench.task_env.resolve_backend``). ``sim_backend="torch"`` steps
PlanarReach-v1's batched torch path, no scene (``ddpp_bench.task_env.TorchTaskEnv``).
Episodes never auto-reset: call ``reset()`` after a truncation, as the training loop does.
"""

from __future__ import annotations

from typing import Any, Literal, get_args

import gymnasium as gym
import torch

from ddpp_bench.choices import check_choice
from ddpp_bench.cpu_vector_env import CPUVectorTaskEnv
from ddpp_bench.task_env import AgentObs, ManiSkillTaskEnv, SimBackend, TorchTaskEnv, resolve_backend
from ddpp_bench.tasks import TaskId, task_class

RenderMode = Literal["rgb_array"]


def make_env(task_id: TaskId, num_envs: int = 1, seed: int = 0, sim_backend: SimBackend = "auto",
             render_mode: str | None = None, video_dir=None, num_workers: int | None = None,
             agent_obs: AgentObs = "pixels", **task_kwargs: Any):
    """Build the batched image env for ``task_id`` (see the module docstring). With
    ``video_dir``, every episode is recorded there as an mp4 (ManiSkill's RecordEpisode).
    ``agent_obs="joint_angles"`` observes float32 joint angles (num_envs, n) instead of images
    (tasks whose joint angles are their whole state: the reaching tasks).
    ``num_workers`` only applies to the CPU backend with ``num_envs > 1``."""
    task_class(task_id)  # a ValueError naming the valid ids
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    backend = resolve_backend(sim_backend, num_envs)
    if backend == "torch":
        if render_mode is not None or video_dir is not None:
            raise ValueError("sim_backend='torch' has no scene to render; use the cpu or gpu backend for videos")
        return TorchTaskEnv(task_id, num_envs, seed, agent_obs=agent_obs, **task_kwargs)
    if backend == "cpu" and num_envs > 1:
        if render_mode is not None or video_dir is not None:
            raise ValueError("render_mode and video_dir need num_envs=1 on the CPU backend")
        return CPUVectorTaskEnv(task_id, num_envs, seed, num_workers, agent_obs=agent_obs, **task_kwargs)
    return ManiSkillTaskEnv(task_id, num_envs, seed, backend, render_mode=render_mode, agent_obs=agent_obs,
                            video_dir=video_dir, **task_kwargs)


class GymTaskEnv(gym.Env):
    """One env of a task as a standard single-env gymnasium env: observations are numpy uint8
    images (C, 84, 84) (channels first, as SB3's CnnPolicy takes them), actions integers,
    rewards floats, ``info`` holds the task's metrics as numbers or numpy arrays. Registered as
    ``ddpp_bench/<task id>``, so ``gym.make("ddpp_bench/FlipCloth-v0")`` builds one."""

    metadata = {"render_modes": list(get_args(RenderMode)), "render_fps": 10}

    def __init__(self, task_id: str, seed: int = 0, sim_backend: str = "auto", render_mode: str | None = None,
                 **task_kwargs: Any):
        if render_mode is not None:
            check_choice(render_mode, RenderMode, "render_mode")
        self.render_mode = render_mode
        self.env = make_env(task_id, num_envs=1, seed=seed, sim_backend=sim_backend, render_mode=render_mode,
                            **task_kwargs)
        self.observation_space = self.env.single_observation_space
        self.action_space = self.env.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)  # gymnasium's np_random, which the API promises
        obs, info = self.env.reset(seed=seed)
        return obs[0].cpu().numpy(), _single_info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return (obs[0].cpu().numpy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]),
                _single_info(info))

    def render(self):
        """The task's render as an (H, W, 3) uint8 array (render_mode="rgb_array"): its scene
        camera with the agent's observation beside it."""
        if self.render_mode is None:
            return None  # gymnasium: no render_mode, nothing rendered
        return self.env.render()[0].cpu().numpy()

    def close(self):
        if self.env is not None:  # closing twice is allowed in gymnasium
            self.env.close()
            self.env = None


def _single_info(info: dict[str, torch.Tensor]) -> dict:
    """The only env's entry of each batched info tensor: a Python number, or a numpy array."""
    return {k: v[0].item() if v[0].ndim == 0 else v[0].cpu().numpy() for k, v in info.items()}


for _task in get_args(TaskId):
    gym.register(f"ddpp_bench/{_task}", entry_point="ddpp_bench.envs:GymTaskEnv", kwargs={"task_id": _task})
