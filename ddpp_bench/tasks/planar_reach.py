"""The n-DOF planar reaching task of Tsurumine et al. (IROS 2017), Sec. IV-A / Figs. 4-6."""

from __future__ import annotations

import math
from typing import Any, Literal, get_args

import numpy as np
import sapien
import torch
from gymnasium import spaces
from gymnasium.vector.utils import batch_space
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.types import SimConfig

from ddpp_bench.choices import EPISODE_STEPS, check_choice
from ddpp_bench.tasks.common import (DiscreteTaskEnv, push_qpos_to_gpu, validate_box_actions,
                                    validate_discrete_actions)

# Joint increments of the paper, in rad; action a moves joint a // 5 by INCREMENTS[a % 5].
INCREMENTS = (-0.0875, -0.0175, 0.0, 0.0175, 0.0875)
MAX_INCREMENT = max(abs(i) for i in INCREMENTS)  # the continuous mode's bound on a joint's step
TARGET_XY = (0.6830, 0.0)
LINK_WIDTH = 0.05  # m; 2 px at 40 px/m, as thin as the paper's figures, visible even at n = 15
SUCCESS_THRESHOLD = 0.05  # m of L1 distance
FIELD_OF_VIEW = 2.1  # m, square, centred on the base: the reachable disc (radius 1 m) and a margin


def planar_joint_positions(qpos: torch.Tensor) -> torch.Tensor:
    """Positions (B, n + 1, 2) of the base, every joint and the tip of a planar chain of n equal
    links of 1/n m, base at (0, 0), for joint angles (B, n)."""
    n = qpos.shape[-1]
    cumulative = torch.cumsum(qpos, dim=-1)
    links = torch.stack([torch.cos(cumulative), torch.sin(cumulative)], dim=-1) / n
    return torch.cat([torch.zeros_like(links[..., :1, :]), torch.cumsum(links, dim=-2)], dim=-2)


def planar_fk(qpos: torch.Tensor) -> torch.Tensor:
    """Analytic tip position (B, 2) of the chain of :func:`planar_joint_positions`."""
    return planar_joint_positions(qpos)[..., -1, :]


# Window pixels per chunk when drawing on the CPU. Unchunked, a batch of 1,024 arms allocates tens
# of MB per draw; glibc hands such blocks back to the OS when they are freed, and faulting their
# pages in again at every step cost more than the drawing's arithmetic. Chunks this size stay in
# the allocator's reach (and the cache); the pixels are those of one batch (tests/test_devices.py).
CPU_CHUNK_ELEMENTS = 2**16


def draw_segments(points: torch.Tensor, image_size: int, px_per_m: float, width_px: float,
                  max_length_m: float) -> torch.Tensor:
    """Anti-aliased drawing of polylines: uint8 (B, H, W) images of the chains ``points``
    (B, k, 2) in metres, as seen from above with world +x up and world +y to the left (the
    SAPIEN top camera's orientation), centred on the origin at ``px_per_m``.

    Each segment is a capsule of ``width_px`` around it. A pixel's value is its covered
    fraction, taken as clamp(width/2 + 1/2 - d, 0, 1) for the distance d (px) of its centre
    from the segment: exact for a pixel crossed by a long grid-aligned strip, and strictly
    monotone in d across the 1-px band at every edge, so a sub-pixel move of any segment changes
    its edge pixels by about 255 x the displacement in px. Segments are merged as
    1 - prod(1 - coverage), so one moving under a partly covered pixel still shows. Only a
    window around each segment is evaluated (the rest of its coverage is 0); its size comes
    from ``max_length_m``, a bound on every segment's length, not from the points, so that
    drawing reads nothing back from the device. On the CPU the batch is drawn in chunks of
    about ``CPU_CHUNK_ELEMENTS`` window pixels."""
    reach = width_px / 2 + 0.5  # coverage is 0 farther than this from a segment
    # pixels floor(lo - reach) .. ceil(hi + reach) - 1 of a segment spanning [lo, hi] (1e-4 px: rounding)
    window = int(math.ceil(max_length_m * px_per_m + 2 * reach + 1e-4)) + 1
    batch = points.shape[0]
    chunk = batch if points.device.type != "cpu" else max(1, CPU_CHUNK_ELEMENTS // ((points.shape[1] - 1) * window**2))
    if chunk >= batch:
        return _draw_windows(points, image_size, px_per_m, reach, window)
    drawn = torch.empty(batch, image_size, image_size, device=points.device, dtype=torch.uint8)
    for first in range(0, batch, chunk):
        drawn[first:first + chunk] = _draw_windows(points[first:first + chunk], image_size, px_per_m, reach, window)
    return drawn


def _draw_windows(points: torch.Tensor, image_size: int, px_per_m: float, reach: float, window: int) -> torch.Tensor:
    """:func:`draw_segments` of one batch, ``window`` pixels square around each segment."""
    centre = image_size / 2
    # (row, col) pixel coordinates; pixel i covers [i, i + 1), its centre is i + 0.5.
    rc = torch.stack([centre - points[..., 0] * px_per_m, centre - points[..., 1] * px_per_m], dim=-1)
    start, seg = rc[:, :-1], rc[:, 1:] - rc[:, :-1]  # (B, n, 2)
    first = torch.floor(torch.minimum(start, start + seg) - reach).long()  # (B, n, 2)
    offsets = torch.arange(window, device=points.device)
    rows = first[..., 0, None] + offsets  # (B, n, K)
    cols = first[..., 1, None] + offsets
    rel_r = (rows + 0.5 - start[..., 0, None])[..., :, None]  # (B, n, K, 1)
    rel_c = (cols + 0.5 - start[..., 1, None])[..., None, :]  # (B, n, 1, K)
    seg_r, seg_c = seg[..., 0, None, None], seg[..., 1, None, None]
    t = ((rel_r * seg_r + rel_c * seg_c) / (seg_r**2 + seg_c**2).clamp_min(1e-12)).clamp(0.0, 1.0)
    dist = torch.hypot(rel_r - t * seg_r, rel_c - t * seg_c)  # (B, n, K, K)
    inside = ((rows >= 0) & (rows < image_size))[..., :, None] & ((cols >= 0) & (cols < image_size))[..., None, :]
    uncovered = torch.where(inside, (dist - reach + 1.0).clamp(0.0, 1.0), 1.0)  # 1 - coverage
    index = torch.where(inside, rows[..., :, None] * image_size + cols[..., None, :], 0).flatten(1)
    # Only the pixels of the windows are computed: the others stay 0, as prod() = 1 leaves them.
    shape = (points.shape[0], image_size * image_size)
    image = torch.empty(shape, device=points.device, dtype=points.dtype)  # 1 x the factors = the factors
    image.scatter_reduce_(1, index, uncovered.flatten(1), reduce="prod", include_self=False)
    values = torch.round((1.0 - image.gather(1, index)) * 255).to(torch.uint8)
    drawn = torch.zeros(shape, device=points.device, dtype=torch.uint8).scatter_(1, index, values)
    return drawn.reshape(-1, image_size, image_size)


def apply_increments(qpos: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Joint angles (B, n) after actions (B,) int64: action a moves joint a // 5 by
    INCREMENTS[a % 5]."""
    increments = torch.tensor(INCREMENTS, dtype=qpos.dtype, device=qpos.device)
    moved = qpos.clone()
    rows = torch.arange(len(actions), device=qpos.device)
    moved[rows, actions // len(INCREMENTS)] += increments[actions % len(INCREMENTS)]
    return moved


def apply_joint_deltas(qpos: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """Joint angles (B, n) after normalised continuous actions (B, n) in [-1, 1]: every joint
    moves by its action times the paper's largest increment."""
    return qpos + deltas * MAX_INCREMENT


def draw_arm(qpos: torch.Tensor, image_size: int) -> torch.Tensor:
    """The drawn top view (B, H, W) uint8 of the arm at joint angles (B, n): its links as
    ``LINK_WIDTH``-wide capsules (:func:`draw_segments`) in the ``FIELD_OF_VIEW`` square."""
    px_per_m = image_size / FIELD_OF_VIEW
    return draw_segments(planar_joint_positions(qpos), image_size, px_per_m, LINK_WIDTH * px_per_m,
                         1.0 / qpos.shape[-1])


# The paper's reward (Sec. III) is printed "r = − |Xtarget − X | + |Ytarget − Y |": read as printed,
# the y-term is added; read as a distance, r = −(|Xtarget − X| + |Ytarget − Y|), the text's missing
# parentheses are assumed. The paper gives no reward values that tell them apart (docs/method.md).
RewardReading = Literal["parenthesised", "printed"]
# Each reading's range of per-step rewards over the reachable (unit) disc, (worst, best):
# parenthesised: 0 at the target, -MAX_L1_DIST at (-1/sqrt 2, +-1/sqrt 2) farthest from it;
# printed: -|X_t - X| + |Y| is best at X = X_t, |Y| = sqrt(1 - X_t^2) (the disc's edge above and
# below the target) and worst at (-1, 0).
MAX_L1_DIST = TARGET_XY[0] + math.sqrt(2.0)
REWARD_RANGE: dict[str, tuple[float, float]] = {
    "parenthesised": (-MAX_L1_DIST, 0.0),
    "printed": (-(TARGET_XY[0] + 1.0), math.sqrt(1.0 - TARGET_XY[0] ** 2)),
}


def paper_reward(ee_pos: torch.Tensor, reading: str) -> torch.Tensor:
    """The paper's reward (..., ) of tip positions ``ee_pos`` (..., 2) under ``reading``: the
    one home of the formula, for the ManiSkill task, the torch batch and the planners."""
    offset = ee_pos - torch.tensor(TARGET_XY, dtype=ee_pos.dtype, device=ee_pos.device)
    if reading == "parenthesised":
        return -offset.abs().sum(-1)
    if reading == "printed":
        return -offset[..., 0].abs() + offset[..., 1].abs()
    raise ValueError(f"unknown reward_reading {reading!r}; valid: {', '.join(get_args(RewardReading))}")


def reach_metrics(qpos: torch.Tensor, success_threshold: float, reading: str) -> dict[str, torch.Tensor]:
    """The task's info for joint angles (B, n): tip ``ee_pos`` (B, 2), its L1 distance to the
    target ``l1_dist``, the reading's ``paper_reward`` and ``success``: the reward within
    ``success_threshold`` of the reading's best (parenthesised: ``l1_dist < success_threshold``)."""
    ee_pos = planar_fk(qpos)
    l1_dist = (ee_pos - torch.tensor(TARGET_XY, dtype=qpos.dtype, device=qpos.device)).abs().sum(-1)
    reward = paper_reward(ee_pos, reading)
    return dict(ee_pos=ee_pos, l1_dist=l1_dist, paper_reward=reward,
                success=reward > REWARD_RANGE[reading][1] - success_threshold)


def reach_reward(info: dict[str, torch.Tensor], reward_mode: str, reading: str) -> torch.Tensor:
    """The reading's ``paper_reward`` ("dense"), rescaled to [0, 1] over the reachable disc
    ("normalized_dense", ManiSkill's PPO baseline's; parenthesised: ``1 - l1_dist / MAX_L1_DIST``),
    ``success`` as 0/1 ("sparse"), or zeros ("none")."""
    if reward_mode == "dense":
        return info["paper_reward"]
    if reward_mode == "normalized_dense":
        worst, best = REWARD_RANGE[reading]
        return 1.0 - (best - info["paper_reward"]) / (best - worst)
    if reward_mode == "sparse":
        return info["success"].float()
    return torch.zeros_like(info["l1_dist"])


def action_deltas(n_links: int) -> torch.Tensor:
    """Joint increments (5 n, n) float64 of every action of the n-link task."""
    increments = torch.tensor(INCREMENTS, dtype=torch.float64)
    actions = torch.arange(len(INCREMENTS) * n_links)
    deltas = torch.zeros(len(actions), n_links, dtype=torch.float64)
    deltas[actions, actions // len(INCREMENTS)] = increments[actions % len(INCREMENTS)]
    return deltas


def sequence_rewards(plans: torch.Tensor, n_links: int, reading: str) -> torch.Tensor:
    """Rewards (P, T) of action sequences (P, T) from the straight start, by the exact kinematics."""
    qpos = torch.cumsum(action_deltas(n_links)[plans], dim=1)  # (P, T, n) joint angles after each step
    return paper_reward(planar_fk(qpos), reading)


def plan_return_to_go(plan: list[int], n_links: int, gamma: float, reading: str) -> float:
    """The discounted return Σ_t γ^t r_t of following ``plan`` from the start pose and then
    holding still forever (γ^T · r_last / (1 − γ)): what an agent's value of the start state
    estimates, since a time-limit truncation bootstraps, had it learned the plan."""
    rewards = sequence_rewards(torch.tensor([plan]), n_links, reading)[0]
    discounts = gamma ** torch.arange(len(plan), dtype=torch.float64)
    return float((discounts * rewards).sum() + gamma ** len(plan) * rewards[-1] / (1.0 - gamma))


Observation = Literal["drawn", "camera"]


@register_env("PlanarReach-v1", max_episode_steps=EPISODE_STEPS)
@register_env("PlanarReach-v0", max_episode_steps=EPISODE_STEPS, observation="camera")
class PlanarReachEnv(DiscreteTaskEnv):
    """
    **Task Description:**
    A planar serial arm of ``n_links`` revolute joints (axes along world +z, first joint at the
    origin, every link 1/n m, total reach 1 m) must bring its tip to the target (0.6830, 0).
    Each step moves one joint by one of the increments [-0.0875, -0.0175, 0, 0.0175, 0.0875] rad:
    ``Discrete(5 n)``, action ``a`` moves joint ``a // 5`` by increment ``a % 5``
    (``control_mode="discrete_joint_increment"``, the paper's and the default). With
    ``control_mode="pd_joint_delta_pos"`` (for continuous-control agents, ManiSkill's PPO and SAC
    baselines among them) the action is a ``Box(-1, 1, (n,))``, clipped, and every joint moves by
    its action times the largest increment, 0.0875 rad. Both are exact kinematic writes (no PD
    lag, no physics step); the continuous one takes the name of ManiSkill's normalised joint-delta
    mode, which its baselines ask for.

    **Observation** (84x84, seen from straight above, world +x up, the whole reachable disc in a
    2.1 m square: 40 px/m; agents use the grayscale): ``observation="drawn"`` (v1, the default)
    draws the links as 2-px-wide anti-aliased capsules whose pixel values are their covered
    fraction (:func:`draw_segments`, batched torch on the env's device), so that every non-zero
    increment changes the image: the smallest one (the last joint by 0.0175 rad at n = 15)
    moves the tip by 0.05 px, which SAPIEN's top camera (``"camera"``, v0) does not always show
    (counts: ``python -m ddpp_bench.bench visibility``, README). The SAPIEN scene stays for the
    videos (``render_camera``) and v0. The target is never in the observation.

    **Randomizations:**
    - none: every episode starts with all joint angles 0 (the arm straight along +x), as in the paper.

    **Success Conditions:**
    - ``l1_dist = |X_t - X| + |Y_t - Y| < success_threshold`` (default 0.05 m) for the tip
      position (X, Y); in general, the step's reward within ``success_threshold`` of the
      reading's best (``reward_reading``, below). Success is reported in ``info`` only: an
      episode never terminates, it is truncated after 30 steps.

    **Reward:** ``-l1_dist`` after the action (``reward_mode="dense"``, the default): the paper's
    reward read as a distance, ``reward_reading="parenthesised"``. The paper prints it without
    the parentheses; ``reward_reading="printed"`` is that reading (the ``PlanarReach*Printed-v1``
    tasks, :class:`PlanarReach6PrintedEnv`). ``"normalized_dense"`` rescales the reading's reward
    to [0, 1] over the reachable disc (here ``1 - l1_dist / MAX_L1_DIST``); ``"sparse"`` gives
    ``success`` as 0/1.
    """

    SUPPORTED_ROBOTS = ["none"]
    SUPPORTED_REWARD_MODES = ("dense", "sparse", "normalized_dense", "none")  # the first is the default
    CONTROL_MODES = ("discrete_joint_increment", "pd_joint_delta_pos")  # the first is the default

    link_width = LINK_WIDTH
    link_height = 0.01
    success_threshold = SUCCESS_THRESHOLD
    obs_channels = 1  # agents see the grayscale image (the paper's 84x84x1 input)
    paper_iterations = 14
    deterministic = True
    episode_metrics = ("l1_dist", "success")
    exploration_metric = ("l1_dist", "min")
    joint_angles_are_state = True
    reference_policies = ("random", "never_move", "planner", "greedy_planner")
    reference_planner = "beam_search"

    default_n_links = 6  # PlanarReach-v0/v1; the 6- and 15-DOF tasks fix theirs
    default_reward_reading: RewardReading = "parenthesised"  # PlanarReach-v0/v1; the named tasks fix theirs

    def __init__(self, *args, n_links: int = default_n_links, reward_reading: RewardReading = default_reward_reading,
                 observation: Observation = "drawn", robot_uids="none", **kwargs):
        if not isinstance(n_links, (int, np.integer)) or n_links < 1:
            raise ValueError(f"n_links must be a positive integer, got {n_links!r}")
        check_choice(reward_reading, RewardReading, "reward_reading")
        self.reward_reading = reward_reading
        if observation not in get_args(Observation):
            raise ValueError(f"observation must be one of {get_args(Observation)}, got {observation!r}")
        control_mode = kwargs.get("control_mode") or self.CONTROL_MODES[0]
        if control_mode not in self.CONTROL_MODES:
            raise ValueError(f"control_mode must be one of {self.CONTROL_MODES} (or None), got {control_mode!r}")
        kwargs["control_mode"] = control_mode  # BaseEnv keeps it as _control_mode
        if observation == "drawn":  # one drawn image and the joint state; no depth or segmentation
            self.SUPPORTED_OBS_MODES = ("state", "state_dict", "none", "rgb")
        self.observation = observation
        self.n_links = int(n_links)
        self.link_length = 1.0 / self.n_links
        self.num_actions = len(INCREMENTS) * self.n_links
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    @classmethod
    def step_reward_range(cls) -> tuple[float, float]:
        return REWARD_RANGE[cls.default_reward_reading]

    @classmethod
    def plan_start_value(cls, plan: list[int], gamma: float) -> float:
        """The discounted return-to-go of ``plan`` from the start state (:func:`plan_return_to_go`)
        on this task's arm under its reading of the reward."""
        return plan_return_to_go(plan, cls.default_n_links, gamma, cls.default_reward_reading)

    # ------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=100, control_freq=100)

    @property
    def _default_sensor_configs(self):
        if self.observation == "drawn":
            return []  # drawn in _get_obs_sensor_data
        # Straight down from 3 m; "up" in the image is world +x.
        height = 3.0
        pose = sapien_utils.look_at(eye=[0, 0, height], target=[0, 0, 0], up=[1, 0, 0])
        fov = 2 * math.atan(FIELD_OF_VIEW / 2 / height)
        return [CameraConfig("top_camera", pose, self.image_size, self.image_size, fov, 0.01, 10)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.35, -1.15, 1.45], target=[0.35, 0, 0], up=[0, 0, 1])
        return CameraConfig("render_camera", pose, 512, 512, 1.0, 0.01, 10)

    @property
    def control_mode(self) -> str:
        # No ManiSkill controller: actions are exact joint writes (RecordEpisode reads this).
        return self._control_mode

    def _action_spaces(self):
        if self.control_mode == "discrete_joint_increment":
            return super()._action_spaces()
        single = spaces.Box(-1.0, 1.0, (self.n_links,), np.float32)
        return single, batch_space(single, n=self.num_envs)  # batched for any num_envs, as ManiSkill's

    def _load_lighting(self, options: dict):
        self.scene.set_ambient_light([0.6, 0.6, 0.6])
        self.scene.add_directional_light([0, 0, -1], [0.8, 0.8, 0.8])

    # ------------------------------------------------------------------ scene
    def _load_scene(self, options: dict):
        builder = self.scene.create_articulation_builder()
        builder.initial_pose = sapien.Pose()
        base = builder.create_link_builder()
        base.set_name("base")
        base.add_cylinder_visual(
            pose=sapien.Pose(q=[0.7071068, 0, 0.7071068, 0]),  # cylinder axis x -> z
            radius=0.04,
            half_length=0.005,
            material=sapien.render.RenderMaterial(base_color=[0.5, 0.5, 0.5, 1]),
        )
        link_material = sapien.render.RenderMaterial(base_color=[1, 1, 1, 1])
        z_axis_joint = [0.7071068, 0, -0.7071068, 0]  # rotates the joint's x axis onto world +z
        half = [self.link_length / 2, self.link_width / 2, self.link_height / 2]
        mass = 0.1
        inertia = [mass * (self.link_width**2 + self.link_height**2) / 12,
                   mass * (self.link_length**2 + self.link_height**2) / 12,
                   mass * (self.link_length**2 + self.link_width**2) / 12]
        parent, offset = base, 0.0
        for i in range(self.n_links):
            link = builder.create_link_builder(parent)
            link.set_name(f"link_{i}")
            link.set_joint_name(f"joint_{i}")
            link.set_joint_properties(
                "revolute",
                limits=[[-np.inf, np.inf]],
                pose_in_parent=sapien.Pose([offset, 0, 0], z_axis_joint),
                pose_in_child=sapien.Pose([0, 0, 0], z_axis_joint),
                friction=0.0,
                damping=0.0,
            )
            link.add_box_visual(pose=sapien.Pose([self.link_length / 2, 0, 0]), half_size=half,
                                material=link_material)
            link.set_mass_and_inertia(mass, sapien.Pose([self.link_length / 2, 0, 0]), inertia)
            parent, offset = link, self.link_length
        self.arm = builder.build(name="planar_arm", fix_root_link=True)
        self.tip_link = self.arm.links_map[f"link_{self.n_links - 1}"]

        self.target = actors.build_sphere(
            self.scene, radius=0.03, color=[1, 0, 0, 1], name="target",
            body_type="kinematic", add_collision=False,
            initial_pose=sapien.Pose([TARGET_XY[0], TARGET_XY[1], 0]),
        )
        # A floor with a 0.1 m grid under the arm, for the videos' sense of scale and motion.
        floor = self.scene.create_actor_builder()
        floor.add_box_visual(pose=sapien.Pose([0, 0, -0.012]), half_size=[1.2, 1.2, 0.002],
                             material=sapien.render.RenderMaterial(base_color=[0.16, 0.18, 0.22, 1]))
        line = sapien.render.RenderMaterial(base_color=[0.32, 0.35, 0.42, 1])
        for k in range(-12, 13):
            floor.add_box_visual(pose=sapien.Pose([k * 0.1, 0, -0.009]), half_size=[0.003, 1.2, 0.001], material=line)
            floor.add_box_visual(pose=sapien.Pose([0, k * 0.1, -0.009]), half_size=[1.2, 0.003, 0.001], material=line)
        floor.initial_pose = sapien.Pose()
        self.floor = floor.build_kinematic(name="floor_grid")
        # The agent sees the arm only, as in the paper; videos show the target and the floor.
        self._hidden_objects += [self.target, self.floor]

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        # One row per reset env: during a reset, ManiSkill's GPU setters write only the rows of
        # the reset mask (the CPU backend's single env is always the one reset).
        rest = torch.zeros(len(env_idx), self.n_links, device=self.device)
        self.arm.set_qpos(rest)
        self.arm.set_qvel(rest)

    # ------------------------------------------------------------------ stepping
    def _step_action(self, action):
        if self.control_mode == "pd_joint_delta_pos":
            actions = validate_box_actions(action, self.n_links, self.num_envs, self.device)
            self.arm.set_qpos(apply_joint_deltas(self.arm.get_qpos(), actions))
        else:
            actions = validate_discrete_actions(action, self.num_actions, self.num_envs, self.device)
            self.arm.set_qpos(apply_increments(self.arm.get_qpos(), actions))
        push_qpos_to_gpu(self)
        return actions

    # ------------------------------------------------------------------ task signals
    def evaluate(self) -> dict[str, Any]:
        # from the joint angles, as the torch path computes it (PlanarReachBatch): the simulated
        # arm's link poses (PhysX's float32 quaternions) serve the videos and v0's camera only
        return reach_metrics(self.arm.get_qpos(), self.success_threshold, self.reward_reading)

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return reach_reward(info, "dense", self.reward_reading)

    def compute_sparse_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return reach_reward(info, "sparse", self.reward_reading)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return reach_reward(info, "normalized_dense", self.reward_reading)

    # ------------------------------------------------------------------ observations / state
    def _get_obs_sensor_data(self, apply_texture_transforms: bool = True) -> dict:
        if self.observation == "camera":
            return super()._get_obs_sensor_data(apply_texture_transforms)
        gray = draw_arm(self.arm.get_qpos(), self.image_size)
        return {"top_view": {"rgb": gray[..., None].expand(-1, -1, -1, 3)}}  # (B, H, W, 3), R = G = B

    def _get_obs_with_sensor_data(self, info: dict, apply_texture_transforms: bool = True) -> dict:
        obs = super()._get_obs_with_sensor_data(info, apply_texture_transforms)
        if self.observation == "drawn":
            del obs["sensor_param"]  # no camera behind the drawn view (and gymnasium refuses an empty Dict)
        return obs

    def _get_obs_agent(self):
        # The arm is a plain articulation, not a ManiSkill agent; report its joints as one would.
        return dict(qpos=self.arm.get_qpos())

    def _get_obs_extra(self, info: dict):
        return dict(ee_pos=info["ee_pos"])

    def get_state_dict(self):
        return self.scene.get_sim_state()


@register_env("PlanarReach6-v1", max_episode_steps=EPISODE_STEPS)
@register_env("PlanarReach6-v0", max_episode_steps=EPISODE_STEPS, observation="camera")
class PlanarReach6Env(PlanarReachEnv):
    """The paper's 6-DOF reaching arm (30 actions). See :class:`PlanarReachEnv`."""

    default_n_links = 6

    def __init__(self, *args, **kwargs):
        super().__init__(*args, n_links=self.default_n_links, reward_reading=self.default_reward_reading, **kwargs)


@register_env("PlanarReach15-v1", max_episode_steps=EPISODE_STEPS)
@register_env("PlanarReach15-v0", max_episode_steps=EPISODE_STEPS, observation="camera")
class PlanarReach15Env(PlanarReachEnv):
    """The paper's 15-DOF reaching arm (75 actions). See :class:`PlanarReachEnv`."""

    default_n_links = 15

    def __init__(self, *args, **kwargs):
        super().__init__(*args, n_links=self.default_n_links, reward_reading=self.default_reward_reading, **kwargs)


PRINTED_CARD = """
    **Reward, as the paper prints it** (Sec. III, with no parentheses)::

        r = − |Xtarget − X | + |Ytarget − Y |

    read literally: ``r = -|X_t - X| + |Y_t - Y|`` (``reward_reading="printed"``), where the
    other tasks read the distance ``r = -(|X_t - X| + |Y_t - Y|)``. The target is unchanged;
    the best reward, ``sqrt(1 - X_t^2) = 0.7304``, is at the disc's edge straight above or below
    it, (X_t, +-0.7304). From the straight start (1, 0) a joint's first-order motion moves the
    tip sideways, by ``d theta`` times its lever arm: the printed reading gains ``|dY|`` at
    once, so every move pays; the distance reading loses ``|dY|`` and gains only the second-order
    ``|dX|``, so standing still is a local optimum (results/DIAGNOSIS.md).

    **Success Conditions:**
    - the step's reward within ``success_threshold`` (0.05) of the best, 0.7304. Reported in
      ``info`` only; episodes are truncated after 30 steps.

    Everything else (actions, observation, no randomization) is :class:`PlanarReachEnv`'s.
    """


@register_env("PlanarReach6Printed-v1", max_episode_steps=EPISODE_STEPS)
class PlanarReach6PrintedEnv(PlanarReach6Env):
    __doc__ = "The paper's 6-DOF reaching arm under its reward as printed.\n" + PRINTED_CARD

    default_reward_reading = "printed"


@register_env("PlanarReach15Printed-v1", max_episode_steps=EPISODE_STEPS)
class PlanarReach15PrintedEnv(PlanarReach15Env):
    __doc__ = "The paper's 15-DOF reaching arm under its reward as printed.\n" + PRINTED_CARD

    default_reward_reading = "printed"


class PlanarReachBatch:
    """PlanarReach-v1 as batched tensors on any device, without a ManiSkill scene: the same
    joint-angle state, increments, drawn view, info and rewards as :class:`PlanarReachEnv`
    (whose methods call the same functions), bit for bit on the CPU. How thousands of reaching
    envs step on one GPU; ``ddpp_bench.envs.make_env(..., sim_backend="torch")`` wraps it."""

    def __init__(self, n_links: int, num_envs: int, device: torch.device | str = "cpu", reward_mode: str = "dense",
                 reward_reading: RewardReading = "parenthesised"):
        if reward_mode not in PlanarReachEnv.SUPPORTED_REWARD_MODES:
            raise ValueError(f"reward_mode must be one of {PlanarReachEnv.SUPPORTED_REWARD_MODES}, got {reward_mode!r}")
        check_choice(reward_reading, RewardReading, "reward_reading")
        self.n_links, self.num_envs, self.reward_mode, self.reward_reading = n_links, num_envs, reward_mode, reward_reading
        self.device = torch.device(device)
        self.num_actions = len(INCREMENTS) * n_links
        self.qpos = torch.zeros(num_envs, n_links, device=self.device)
        self.elapsed_steps = torch.zeros(num_envs, dtype=torch.int32, device=self.device)

    @classmethod
    def for_task(cls, task: type[PlanarReachEnv], num_envs: int, device: torch.device | str,
                 **task_kwargs) -> PlanarReachBatch:
        """The batch of registered task class ``task`` with its ``gym.make`` kwargs; a
        ValueError names what the torch path does not take."""
        if task_kwargs.get("observation", "drawn") != "drawn":
            raise ValueError("sim_backend='torch' draws the arm (the v1 tasks); SAPIEN's camera (v0) needs a scene")
        unknown = set(task_kwargs) - {"observation", "n_links", "reward_mode", "reward_reading"}
        if unknown:
            raise ValueError(f"sim_backend='torch' takes no {', '.join(sorted(unknown))} for the reaching tasks")
        return cls(task_kwargs.get("n_links", task.default_n_links), num_envs, device,
                   task_kwargs.get("reward_mode", "dense"), task_kwargs.get("reward_reading", task.default_reward_reading))

    def _observe(self) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        gray = draw_arm(self.qpos, PlanarReachEnv.image_size)[:, None]  # (B, 1, H, W)
        return gray, reach_metrics(self.qpos, PlanarReachEnv.success_threshold, self.reward_reading)

    def reset(self, env_idx: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Every env (or those of ``env_idx``) back to the straight arm; the observation and info."""
        rows = slice(None) if env_idx is None else torch.as_tensor(env_idx, device=self.device)
        self.qpos[rows] = 0.0
        self.elapsed_steps[rows] = 0
        return self._observe()

    def step(self, actions):
        """(obs, reward, terminated, truncated, info) after ``actions`` (B,); episodes are
        truncated after EPISODE_STEPS and never terminate, as in the ManiSkill task."""
        actions = validate_discrete_actions(actions, self.num_actions, self.num_envs, self.device)
        self.qpos = apply_increments(self.qpos, actions)
        self.elapsed_steps += 1
        obs, info = self._observe()
        truncated = self.elapsed_steps >= EPISODE_STEPS
        return obs, reach_reward(info, self.reward_mode, self.reward_reading), torch.zeros_like(truncated), truncated, info


PlanarReachEnv.torch_batch = PlanarReachBatch  # defined after it: the batch reads the task's constants
