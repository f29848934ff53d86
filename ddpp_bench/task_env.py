"""The batched task env of one ManiSkill process, and what every batched task env shares.

See ``ddpp_bench.envs`` for the interface; ``ddpp_bench.cpu_vector_env`` spreads CPU envs over
processes.
"""

from __future__ import annotations

import platform
import sys
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
import torch

from mani_skill.utils.registration import REGISTERED_ENVS

import ddpp_bench.tasks  # noqa: F401  (registers the tasks)
from ddpp_bench.choices import AgentObs, SimBackend, check_choice
from ddpp_bench.tasks import task_class
from ddpp_bench.tasks.common import rgb_to_gray


# "auto" batches the envs in one GPU scene from this many on. Below it the CPU backend (one core
# per env) keeps up, and the GPU serves the learner, which dominates sample-efficient training.
GPU_SIM_MIN_ENVS = 32


class BackendUnavailable(SystemExit):
    """A simulation backend that cannot start on this machine; its message is one line."""


def physx_gpu_library() -> Path:
    """Where SAPIEN looks for PhysX's GPU library (``sapien.physx.enable_gpu`` downloads it there
    from GitHub at first use when it is missing)."""
    import sapien.physx

    name = "PhysXGpu_64.dll" if platform.system() == "Windows" else "libPhysXGpu_64.so"
    return Path.home() / ".sapien" / "physx" / sapien.physx.version() / name


def resolve_backend(sim_backend: SimBackend, num_envs: int = 1, cuda: bool | None = None,
                    physx_gpu: bool | None = None) -> Literal["cpu", "gpu", "torch"]:
    """The simulation backend to run: "gpu" needs CUDA and PhysX's GPU library, and stops with one
    line naming what is missing; "auto" is the GPU for ``num_envs >= GPU_SIM_MIN_ENVS`` where both
    are present, else the CPU (saying so where only the library is missing). ``cuda`` and
    ``physx_gpu`` default to what this machine has."""
    check_choice(sim_backend, SimBackend, "sim_backend")
    if sim_backend in ("cpu", "torch"):
        return sim_backend
    cuda = torch.cuda.is_available() if cuda is None else cuda
    if sim_backend == "auto" and (not cuda or num_envs < GPU_SIM_MIN_ENVS):
        return "cpu"
    if not cuda:
        raise BackendUnavailable("sim_backend='gpu' needs a CUDA device, and torch sees none")
    library = physx_gpu_library()
    if not (library.exists() if physx_gpu is None else physx_gpu):
        missing = (f"PhysX's GPU library {library.name} is not installed (SAPIEN looks for it at {library}; "
                   f"unzip SAPIEN's physx-precompiled linux-so.zip for PhysX {library.parent.name} there)")
        if sim_backend == "gpu":
            raise BackendUnavailable(f"sim_backend='gpu' cannot start: {missing}")
        print(f"sim_backend='auto': the CPU backend, since {missing}", file=sys.stderr)
        return "cpu"
    return "gpu"


def render_backend(sim_backend: Literal["cpu", "gpu"], cuda: bool) -> Literal["cpu", "gpu"]:
    """SAPIEN's render device for a simulation backend: the GPU wherever CUDA is visible (it may
    have no CPU Vulkan driver, and renders far faster), else the CPU (lavapipe). With the CPU
    simulation on a CUDA machine, images then come as CUDA tensors: ``ManiSkillTaskEnv`` moves
    them to the simulation's device."""
    return "gpu" if sim_backend == "gpu" or cuda else "cpu"


def episode_seeds(seed, num_envs: int) -> list[int] | None:
    """Per-env episode seeds from a reset's ``seed``: ``seed + i`` for env i of an int, or a
    sequence of ``num_envs`` seeds as given (None stays None: continue the envs' generators)."""
    if seed is None:
        return None
    if isinstance(seed, (int, np.integer)):
        return [int(seed) + i for i in range(num_envs)]
    seeds = [int(s) for s in seed]
    if len(seeds) != num_envs:
        raise ValueError(f"reset got {len(seeds)} seeds for {num_envs} envs")
    return seeds


class TaskEnv:
    """Base of the batched task envs: their attributes (``task_id``, ``num_envs``, ``seed``,
    ``sim_backend``, ``num_actions``, ``obs_shape``), gymnasium's vector-env spaces, and seeding:
    the first reset is always seeded (with ``seed``), so runs are reproducible."""

    def __init__(self, task_id: str, num_envs: int, seed: int, sim_backend: str):
        self.task_id, self.num_envs, self.seed, self.sim_backend = task_id, num_envs, seed, sim_backend
        self._seeded = False

    def _set_shapes(self, num_actions: int, obs_shape: tuple[int, ...]) -> None:
        self.num_actions, self.obs_shape = num_actions, obs_shape
        if len(obs_shape) == 3:
            self.single_observation_space = gym.spaces.Box(0, 255, obs_shape, np.uint8)
        else:  # joint angles (rad; unbounded: the reaching joints have no limits)
            self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, obs_shape, np.float32)
        self.single_action_space = gym.spaces.Discrete(num_actions)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def _reset_seeds(self, seed) -> list[int] | None:
        """The episode seeds of a reset (see episode_seeds); the first reset uses ``self.seed``."""
        if seed is None and not self._seeded:
            seed = self.seed
        self._seeded = True
        return episode_seeds(seed, self.num_envs)

    def act_and_step(self, policy, obs: torch.Tensor):
        """``actions = policy(obs, rows)`` for all envs (``rows = range(num_envs)``), then
        ``step(actions)``; returns (actions, step results)."""
        actions = policy(obs, range(self.num_envs))
        return actions, self.step(actions)


def _agent_obs(obs: dict, channels: int, kind: AgentObs, device: torch.device) -> torch.Tensor:
    """The agent's observation on the simulation's ``device`` from a ManiSkill rgb observation
    dict: (B, C, H, W) uint8 images, or (B, n) float32 joint angles."""
    if kind == "joint_angles":
        return obs["agent"]["qpos"].float().to(device)
    (camera,) = obs["sensor_data"].values()  # every ddpp-bench task has exactly one sensor
    rgb = camera["rgb"].to(device).permute(0, 3, 1, 2)
    return rgb_to_gray(rgb) if channels == 1 else rgb.contiguous()


def _task_info(info: dict, device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device) for k, v in info.items() if k != "elapsed_steps" and isinstance(v, torch.Tensor)}


class ManiSkillTaskEnv(TaskEnv):
    """All envs in one ManiSkill process: the GPU backend, or the CPU backend with one env."""

    def __init__(self, task_id: str, num_envs: int, seed: int, sim_backend: Literal["cpu", "gpu"],
                 render_mode=None, video_dir=None, agent_obs: AgentObs = "pixels", **task_kwargs):
        super().__init__(task_id, num_envs, seed, sim_backend)
        check_choice(agent_obs, AgentObs, "agent_obs")
        if agent_obs == "joint_angles" and not task_class(task_id).joint_angles_are_state:
            raise ValueError(f"agent_obs='joint_angles' needs a task whose joint angles are its whole state; "
                             f"{task_id}'s are not")
        self.agent_obs = agent_obs
        self.env = gym.make(task_id, num_envs=num_envs, obs_mode="rgb", sim_backend=sim_backend,
                            render_backend=render_backend(sim_backend, torch.cuda.is_available()),
                            render_mode="rgb_array" if video_dir else render_mode, **task_kwargs)
        if video_dir is not None:
            from mani_skill.utils.wrappers import RecordEpisode

            # Videos show the task's render (the scene camera and the agent's observation beside
            # it), each step's reward and info written on it. render_substeps: tasks whose one
            # action is a long motion (FlipCloth's pick and place) render their intermediate frames too.
            self.env = RecordEpisode(self.env, output_dir=str(video_dir), save_trajectory=False,
                                     max_steps_per_video=self.env.unwrapped.spec.max_episode_steps,
                                     avoid_overwriting_video=True, video_fps=10, render_substeps=True,
                                     info_on_video=True)
        task = self.env.unwrapped
        self.channels = task.obs_channels
        self._set_shapes(task.num_actions, (task.num_actions // 5,) if agent_obs == "joint_angles"  # 5 increments per joint
                         else (task.obs_channels, task.image_size, task.image_size))

    @property
    def unwrapped(self):
        return self.env.unwrapped

    def reset(self, seed: int | list[int] | None = None, env_idx: torch.Tensor | None = None):
        """Reset all envs, or only ``env_idx`` (a partial reset; the others keep their state).
        Env i of the batch gets the episode seed ``seed + i``, or ``seed[i]`` for a list."""
        seeds = self._reset_seeds(seed)
        options = {} if env_idx is None else {"env_idx": torch.as_tensor(env_idx, device=self.unwrapped.device)}
        if env_idx is not None and seeds is not None:
            seeds = [seeds[int(i)] for i in options["env_idx"]]
        obs, info = self.env.reset(seed=seeds if self.num_envs > 1 or seeds is None else seeds[0], options=options)
        device = self.unwrapped.device
        return _agent_obs(obs, self.channels, self.agent_obs, device), _task_info(info, device)

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        device = self.unwrapped.device
        return (_agent_obs(obs, self.channels, self.agent_obs, device), reward.to(device), terminated.to(device),
                truncated.to(device), _task_info(info, device))

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()


class TorchTaskEnv(TaskEnv):
    """A task's batched torch path (``sim_backend="torch"``): all envs as tensors on one device,
    no ManiSkill scene, with the ManiSkill task's observations and rewards."""

    def __init__(self, task_id: str, num_envs: int, seed: int, agent_obs: AgentObs = "pixels",
                 device: torch.device | str | None = None, **task_kwargs):
        super().__init__(task_id, num_envs, seed, "torch")
        cls = task_class(task_id)
        if cls.torch_batch is None:
            raise ValueError(f"{task_id} has no batched torch path (sim_backend='torch'); use 'cpu' or 'gpu'")
        check_choice(agent_obs, AgentObs, "agent_obs")
        self.agent_obs = agent_obs
        device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        try:
            self.task = cls.torch_batch.for_task(cls, num_envs, device, **(REGISTERED_ENVS[task_id].default_kwargs
                                                                            | task_kwargs))
        except ValueError as err:
            raise ValueError(f"{task_id}: {err}") from None
        self.device = device
        self._set_shapes(self.task.num_actions, (self.task.qpos.shape[1],) if agent_obs == "joint_angles"
                         else (cls.obs_channels, cls.image_size, cls.image_size))

    def _obs(self, gray: torch.Tensor) -> torch.Tensor:
        return self.task.qpos.clone() if self.agent_obs == "joint_angles" else gray

    def reset(self, seed: int | list[int] | None = None, env_idx: torch.Tensor | None = None):
        """As ``ManiSkillTaskEnv.reset``; the reaching task draws nothing at reset, so seeds only
        keep the interface."""
        self._reset_seeds(seed)
        gray, info = self.task.reset(env_idx)
        return self._obs(gray), info

    def step(self, actions):
        gray, reward, terminated, truncated, info = self.task.step(actions)
        return self._obs(gray), reward, terminated, truncated, info

    def close(self):
        pass
