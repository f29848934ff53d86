"""Pieces shared by the ddpp-bench tasks: discrete-action validation, image conversion and
kinematic pose writes on the GPU backend."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.envs.utils.randomization.batched_rng import BatchedRNG
from mani_skill.utils import common


def validate_discrete_actions(actions, num_actions: int, num_envs: int, device) -> torch.Tensor:
    """Return ``actions`` as an int64 tensor of shape (num_envs,), or raise a ValueError that says
    what was expected. Accepts python ints (num_envs == 1), numpy arrays and torch tensors."""
    expected = f"an integer tensor of shape ({num_envs},) with values in [0, {num_actions})"
    if isinstance(actions, (bool, np.bool_)):
        raise ValueError(f"bad action {actions!r}: expected {expected}")
    if isinstance(actions, (int, np.integer)):
        actions = torch.tensor([int(actions)])
    elif isinstance(actions, np.ndarray):
        actions = torch.from_numpy(actions)
    elif not isinstance(actions, torch.Tensor):
        raise ValueError(f"bad action of type {type(actions).__name__}: expected {expected}")
    if actions.dtype.is_floating_point or actions.dtype.is_complex or actions.dtype == torch.bool:
        raise ValueError(f"bad action dtype {actions.dtype}: expected {expected}")
    if actions.ndim == 0 and num_envs == 1:
        actions = actions.reshape(1)
    if tuple(actions.shape) != (num_envs,):
        raise ValueError(f"bad action shape {tuple(actions.shape)}: expected {expected}")
    if actions.device.type == "cpu":
        if len(actions) and (int(actions.min()) < 0 or int(actions.max()) >= num_actions):
            raise ValueError(
                f"action out of range (min {int(actions.min())}, max {int(actions.max())}): expected {expected}"
            )
    else:
        # Actions already on an accelerator are checked without a host sync: an out-of-range
        # index would fault the step's gather kernels anyway; this makes it fail here.
        torch._assert_async(((actions >= 0) & (actions < num_actions)).all())
    return actions.to(device=device, dtype=torch.int64)


def validate_box_actions(actions, dim: int, num_envs: int, device) -> torch.Tensor:
    """Return ``actions`` as a float32 tensor (num_envs, dim) clipped to [-1, 1] (ManiSkill's
    normalised controllers clip too), or raise a ValueError that says what was expected. Takes
    numpy arrays and torch tensors, batched or, with one env, unbatched (dim,)."""
    expected = f"a float array of shape ({num_envs}, {dim}) or ({dim},) with one env, finite"
    if isinstance(actions, np.ndarray):
        actions = torch.from_numpy(actions)
    elif not isinstance(actions, torch.Tensor):
        raise ValueError(f"bad action of type {type(actions).__name__}: expected {expected}")
    if not actions.dtype.is_floating_point:
        raise ValueError(f"bad action dtype {actions.dtype}: expected {expected}")
    if tuple(actions.shape) == (dim,) and num_envs == 1:
        actions = actions.reshape(1, dim)
    if tuple(actions.shape) != (num_envs, dim):
        raise ValueError(f"bad action shape {tuple(actions.shape)}: expected {expected}")
    if actions.device.type == "cpu" and not bool(torch.isfinite(actions).all()):
        raise ValueError(f"non-finite action {actions.tolist()}: expected {expected}")
    return actions.to(device=device, dtype=torch.float32).clamp(-1.0, 1.0)


def rgb_to_gray(rgb: torch.Tensor) -> torch.Tensor:
    """ITU-R 601 luma of uint8 images (..., 3, H, W) -> uint8 (..., 1, H, W), in integer
    arithmetic: (77 R + 150 G + 29 B + 128) >> 8."""
    r, g, b = rgb.to(torch.int32).unbind(-3)
    return ((77 * r + 150 * g + 29 * b + 128) >> 8).unsqueeze(-3).to(torch.uint8)


def push_qpos_to_gpu(env: BaseEnv, qvel: bool = False):
    """After ``set_qpos`` (and ``set_qvel`` with ``qvel``) outside ManiSkill's step/reset: on the
    GPU backend the write only reached the batched buffers, so apply it to PhysX, recompute the
    link poses and read them back (link poses and renders then see it). No-op on CPU."""
    if not env.gpu_sim_enabled:
        return
    env.scene.px.gpu_apply_articulation_qpos()
    if qvel:
        env.scene.px.gpu_apply_articulation_qvel()
    env.scene.px.gpu_update_articulation_kinematics()
    env.scene._gpu_fetch_all()


class IntDiscrete(spaces.Discrete):
    """``Discrete`` whose samples are Python ints: ManiSkill 3.0.1's RecordEpisode batches an
    int action when it saves a trajectory, but leaves a numpy scalar 0-d and fails on it."""

    def sample(self, mask=None) -> int:
        return int(super().sample(mask))


class DiscreteTaskEnv(BaseEnv):
    """Base of the ddpp-bench tasks: a ``Discrete(num_actions)`` action space (``MultiDiscrete``
    over envs; a task may offer a continuous control mode too, see ``_action_spaces``), episodes
    that never terminate (the paper's are truncated after T steps; success goes to ``info`` only),
    and gymnasium-style seeding of ``np_random`` on ``reset(seed=...)``.
    Subclasses set ``self.num_actions`` before calling ``super().__init__``."""

    num_actions: int
    image_size = 84
    # What the training loop needs to know of a task beyond its env:
    paper_iterations: int  # the paper's iterations of M = 5 episodes x T = 30 steps
    deterministic: bool  # no randomness at reset or step: one greedy evaluation episode tells everything
    episode_metrics: tuple[str, ...]  # info keys logged at the end of each greedy evaluation episode
    # (info key, "min" or "max"): its best value over an iteration's training steps is logged as
    # train_<min|max>_<key> (how close does exploration ever get?).
    exploration_metric: tuple[str, str]
    # The robot's joint angles are the whole state, so agents may observe them instead of the
    # image (agent_obs="joint_angles": perception taken out of the problem).
    joint_angles_are_state = False
    # The reference policies the leaderboard scores against (ddpp_bench.evidence.reference computes them):
    # "random" for every task; "never_move" where an action holds the start pose; "planner"
    # with the planner ``reference_planner`` names ("beam_search": over exact kinematics, for a
    # deterministic task; "lookahead": tries the actions in the simulator itself); "ceiling",
    # the return of being in the solved state at every step (``show_solved_state``), where no
    # planner reaches it.
    reference_policies: tuple[str, ...] = ("random",)
    reference_planner: str | None = None
    # The task's batched torch path without a ManiSkill scene (sim_backend="torch"), if it has one.
    torch_batch: type | None = None

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.single_action_space, self.action_space = self._action_spaces()
        self._orig_single_action_space = self.single_action_space

    def _action_spaces(self) -> tuple[spaces.Space, spaces.Space]:
        """(single, batched) action spaces: ``Discrete(num_actions)``, and the same space when
        there is one env, ``MultiDiscrete`` over the envs otherwise (the agents' discrete actions)."""
        single = IntDiscrete(self.num_actions)
        return single, single if self.num_envs == 1 else spaces.MultiDiscrete([self.num_actions] * self.num_envs)

    def reset(self, seed=None, options=None):
        # ManiSkill seeds its own batched RNGs; gymnasium's checker also expects np_random seeded.
        gym.Env.reset(self, seed=seed if isinstance(seed, (int, np.integer)) else None)
        return super().reset(seed=seed, options=options)

    def _set_episode_rng(self, seed, env_idx: torch.Tensor):
        """A partial reset seeded with one seed per reset env reseeds those envs' generators
        only. ManiSkill 3.0.1 instead rebuilds the batched RNG at ``len(env_idx)`` generators,
        so that ``_batched_episode_rng[env_idx]`` picks the wrong ones (or none)."""
        partial = (seed is not None and np.iterable(seed) and self._batched_episode_rng is not None
                   and len(seed) == len(env_idx) < self.num_envs)
        if not partial:
            return super()._set_episode_rng(seed, env_idx)
        idx = common.to_numpy(env_idx)
        self._episode_seed[idx] = common.to_numpy(seed, dtype=np.int64)
        self._batched_episode_rng[idx] = BatchedRNG.from_seeds(self._episode_seed[idx],
                                                               backend=self._batched_rng_backend).rngs
        self._episode_rng = self._batched_episode_rng[0]

    @classmethod
    def step_reward_range(cls) -> tuple[float, float]:
        """(worst, best) of one step's reward (reward_mode="dense", the default): every
        episode's return lies within steps x that. choices.STEP_REWARD_BOUNDS holds them for the
        layers that read runs without the simulator."""
        raise NotImplementedError(f"{cls.__name__} names no reward range")

    def show_solved_state(self) -> None:
        """Put every env in its best state, whose reward is the task's highest (tasks with a
        "ceiling" reference)."""
        raise NotImplementedError(f"{type(self).__name__} has no solved state to show")

    def step(self, action):
        obs, reward, _, truncated, info = super().step(action)
        return obs, reward, torch.zeros_like(truncated), truncated, info

    def render_rgb_array(self, camera_name: str | None = None):
        """The scene camera's image with the agent's 84x84 observation beside it, enlarged to
        the same height: what videos (RecordEpisode) and ``render()`` show. With ``camera_name``,
        that camera's image alone."""
        scene = super().render_rgb_array(camera_name)
        if scene is None or camera_name is not None:
            return scene
        (view,) = (images["rgb"] for images in self._get_obs_sensor_data().values())
        height = scene.shape[1]
        view = torch.nn.functional.interpolate(view.to(scene.device).permute(0, 3, 1, 2).float(),
                                               size=(height, height), mode="nearest-exact")  # pixels kept square
        gap = torch.full_like(scene[:, :, :8], 255)
        return torch.cat([scene, gap, view.permute(0, 2, 3, 1).to(scene.dtype)], dim=2)
