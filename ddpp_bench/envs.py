"""The agent-facing environment factory: every task as a batched env of uint8 image tensors.

``make_env(task_id, num_envs, seed, sim_backend)`` returns an object with

- ``reset(seed=None) -> (obs, info)``: ``obs`` is ``torch.uint8`` of shape (num_envs, C, 84, 84)
  (C = 1 grayscale for the reaching tasks, 3 RGB for FlipCloth);
- ``step(actions) -> (obs, reward, terminated, truncated, info)`` for an integer tensor
  (num_envs,); ``reward``/``terminated``/``truncated`` are (num_envs,) tensors and ``info`` holds
  the task's metrics (``ee_pos``, ``l1_dist``, ``success``, ``red_fraction``, ...) as tensors;
- ``num_envs``, ``num_actions``, ``obs_shape``, ``task_id``, ``sim_backend``, ``close()``.

``sim_backend="gpu"`` runs all envs in one ManiSkill process (batched on CUDA). The CPU backend
simulates one env per process, so ``num_envs > 1`` on CPU runs that many spawn-context worker
processes through gymnasium's ``AsyncVectorEnv``. ``"auto"`` picks the GPU where CUDA is present.
Episodes never auto-reset: call ``reset()`` after a truncation, as the training loop does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import ddpp_bench.tasks  # noqa: F401  (registers the tasks)
from ddpp_bench.tasks.common import rgb_to_gray, validate_discrete_actions


@dataclass(frozen=True)
class TaskSpec:
    """What the training loop needs to know of a task beyond its env."""

    iterations: int
    """The paper's number of iterations (M = 5 episodes of T = 30 steps each)."""
    deterministic: bool
    """No randomness at reset or step: one greedy evaluation episode tells everything."""
    episode_metrics: tuple[str, ...]
    """info keys logged at the end of each greedy evaluation episode."""


TASK_SPECS = {
    "PlanarReach6-v0": TaskSpec(14, True, ("l1_dist", "success")),
    "PlanarReach15-v0": TaskSpec(14, True, ("l1_dist", "success")),
    "PlanarReach-v0": TaskSpec(14, True, ("l1_dist", "success")),
    "FlipCloth-v0": TaskSpec(16, False, ("red_fraction",)),
}
TASKS = tuple(TASK_SPECS)


def check_task(task_id: str) -> str:
    if task_id not in TASKS:
        raise ValueError(f"unknown task '{task_id}'; valid: {', '.join(TASKS)}")
    return task_id


def resolve_backend(sim_backend: str) -> str:
    if sim_backend not in ("auto", "cpu", "gpu"):
        raise ValueError(f"unknown sim_backend '{sim_backend}'; valid: auto, cpu, gpu")
    if sim_backend == "auto":
        return "gpu" if torch.cuda.is_available() else "cpu"
    if sim_backend == "gpu" and not torch.cuda.is_available():
        raise ValueError("sim_backend='gpu' needs a CUDA device, and torch sees none")
    return sim_backend


def _make_maniskill_env(task_id: str, num_envs: int, sim_backend: str, render_mode, task_kwargs):
    render_backend = "gpu" if torch.cuda.is_available() else "cpu"
    return gym.make(
        task_id, num_envs=num_envs, obs_mode="rgb", sim_backend=sim_backend,
        render_backend=render_backend, render_mode=render_mode, **task_kwargs,
    )


def _image_obs(obs: dict, channels: int) -> torch.Tensor:
    """(B, C, H, W) uint8 agent observation from a ManiSkill rgb observation dict."""
    (camera,) = obs["sensor_data"].values()  # every ddpp-bench task has exactly one sensor
    rgb = camera["rgb"].permute(0, 3, 1, 2)
    return rgb_to_gray(rgb) if channels == 1 else rgb.contiguous()


def _task_info(info: dict) -> dict[str, torch.Tensor]:
    return {k: v for k, v in info.items() if k != "elapsed_steps" and isinstance(v, torch.Tensor)}


class ManiSkillTaskEnv:
    """All envs in one ManiSkill process: the GPU backend, or the CPU backend with one env."""

    def __init__(self, task_id: str, num_envs: int, seed: int, sim_backend: str,
                 render_mode=None, video_dir=None, **task_kwargs):
        self.task_id, self.num_envs, self.seed, self.sim_backend = task_id, num_envs, seed, sim_backend
        self.env = _make_maniskill_env(task_id, num_envs, sim_backend,
                                       "rgb_array" if video_dir else render_mode, task_kwargs)
        if video_dir is not None:
            from mani_skill.utils.wrappers import RecordEpisode

            # Videos come from the task's human-view camera, not the 84x84 observation.
            # render_substeps: tasks whose one action is a long motion (FlipCloth's pick and
            # place) render their intermediate frames too.
            self.env = RecordEpisode(self.env, output_dir=str(video_dir), save_trajectory=False,
                                     max_steps_per_video=self.env.unwrapped.spec.max_episode_steps,
                                     avoid_overwriting_video=True, video_fps=10, render_substeps=True)
        task = self.env.unwrapped
        self.num_actions = task.num_actions
        self.obs_shape = (task.obs_channels, task.image_size, task.image_size)
        self.channels = task.obs_channels
        self._seeded = False

    @property
    def unwrapped(self):
        return self.env.unwrapped

    def reset(self, seed: int | None = None, env_idx: torch.Tensor | None = None):
        """Reset all envs, or only ``env_idx`` (a partial reset; the others keep their state).
        Env i of the batch gets the episode seed ``seed + i``."""
        if seed is None and not self._seeded:
            seed = self.seed  # the first reset is always seeded, so runs are reproducible
        self._seeded = True
        seeds = None if seed is None else [seed + i for i in range(self.num_envs)]
        options = {} if env_idx is None else {"env_idx": torch.as_tensor(env_idx, device=self.unwrapped.device)}
        if env_idx is not None and seeds is not None:
            seeds = [seeds[int(i)] for i in options["env_idx"]]
        obs, info = self.env.reset(seed=seeds if self.num_envs > 1 else seed, options=options)
        return _image_obs(obs, self.channels), _task_info(info)

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        return _image_obs(obs, self.channels), reward, terminated, truncated, _task_info(info)

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()


class _CPUWorkerEnv(gym.Wrapper):
    """One CPU ManiSkill env as a plain gymnasium env with numpy (C, H, W) uint8 observations."""

    def __init__(self, task_id: str, task_kwargs: dict):
        torch.set_num_threads(1)  # torch and lavapipe threads otherwise fight over the cores
        from mani_skill.utils.wrappers import CPUGymWrapper

        env = CPUGymWrapper(_make_maniskill_env(task_id, 1, "cpu", None, task_kwargs))
        super().__init__(env)
        task = env.unwrapped
        self.channels = task.obs_channels
        shape = (task.obs_channels, task.image_size, task.image_size)
        self.observation_space = gym.spaces.Box(0, 255, shape, np.uint8)

    def _obs(self, obs) -> np.ndarray:
        batched = {"sensor_data": {k: {"rgb": torch.as_tensor(v["rgb"])[None]}
                                   for k, v in obs["sensor_data"].items()}}
        return _image_obs(batched, self.channels)[0].numpy()

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._obs(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(int(action))
        return self._obs(obs), reward, terminated, truncated, info


class CPUVectorTaskEnv:
    """``num_envs`` CPU ManiSkill envs in spawn-context worker processes (AsyncVectorEnv)."""

    def __init__(self, task_id: str, num_envs: int, seed: int, **task_kwargs):
        self.task_id, self.num_envs, self.seed, self.sim_backend = task_id, num_envs, seed, "cpu"
        probe = gym.make(task_id, obs_mode="none", sim_backend="cpu", render_backend="none", **task_kwargs)
        task = probe.unwrapped
        self.num_actions = task.num_actions
        self.obs_shape = (task.obs_channels, task.image_size, task.image_size)
        self._info_keys = tuple(task.evaluate().keys())
        probe.close()
        fns = [lambda: _CPUWorkerEnv(task_id, task_kwargs) for _ in range(num_envs)]
        self.env = gym.vector.AsyncVectorEnv(fns, context="spawn", shared_memory=True)
        self._seeded = False

    def _info(self, info: dict) -> dict[str, torch.Tensor]:
        out = {k: torch.as_tensor(np.asarray(info[k])) for k in self._info_keys if k in info}
        # CPUGymWrapper hands back numpy float64; match the single-process env's float32.
        return {k: v.float() if v.is_floating_point() else v for k, v in out.items()}

    def reset(self, seed: int | None = None):
        if seed is None and not self._seeded:
            seed = self.seed
        self._seeded = True
        obs, info = self.env.reset(seed=None if seed is None else [seed + i for i in range(self.num_envs)])
        return torch.from_numpy(obs), self._info(info)

    def step(self, actions):
        actions = validate_discrete_actions(actions, self.num_actions, self.num_envs, "cpu")
        obs, reward, terminated, truncated, info = self.env.step(actions.numpy())
        return (torch.from_numpy(obs), torch.as_tensor(reward, dtype=torch.float32),
                torch.as_tensor(terminated), torch.as_tensor(truncated), self._info(info))

    def render(self):
        raise NotImplementedError("render() is only available in a single-process env (num_envs=1 on CPU)")

    def close(self):
        self.env.close()


def make_env(task_id: str, num_envs: int = 1, seed: int = 0, sim_backend: str = "auto",
             render_mode: str | None = None, video_dir=None, **task_kwargs: Any):
    """Build the batched image env for ``task_id`` (see the module docstring). With
    ``video_dir``, every episode is recorded there as an mp4 (ManiSkill's RecordEpisode)."""
    check_task(task_id)
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    backend = resolve_backend(sim_backend)
    if backend == "cpu" and num_envs > 1:
        if render_mode is not None or video_dir is not None:
            raise ValueError("render_mode and video_dir need num_envs=1 on the CPU backend")
        return CPUVectorTaskEnv(task_id, num_envs, seed, **task_kwargs)
    return ManiSkillTaskEnv(task_id, num_envs, seed, backend, render_mode=render_mode,
                            video_dir=video_dir, **task_kwargs)
