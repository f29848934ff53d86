"""Handkerchief flipping with the NEXTAGE humanoid (Tsurumine et al., IROS 2017, Sec. IV-B,
Figs. 7-9), with a simulated two-coloured cloth."""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass, replace
from typing import Any, Literal, Optional, get_args

import numpy as np
import sapien
import torch
import mani_skill.render.utils as render_utils
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.types import SimConfig

from ddpp_bench.cloth import Cloth, ClothConfig, is_red
from ddpp_bench.cloth.render import make_cloth_renderer
from ddpp_bench.robots import Nextage, NextageKinematics
from ddpp_bench.choices import EPISODE_STEPS
from ddpp_bench.tasks.common import DiscreteTaskEnv, push_qpos_to_gpu, validate_discrete_actions


# ---- scene layout (world frame; the robot's WAIST is at (0, 0, 0.97), axis-aligned) -------- #
ROOT_Z = Nextage.ROOT_HEIGHT  # 0.97 m
TABLE_TOP_Z = 0.775  # m above the floor = WAIST z -0.195 (docs/robot.md: Gazebo's cafe_table)
TABLE_X = (0.12, 0.82)  # front edge 1 cm ahead of the pedestal front (x 0.11), 0.70 m deep
TABLE_HALF_WIDTH = 0.45  # y -0.45 .. +0.45
TABLE_THICKNESS = 0.04

# ---- cloth ---------------------------------------------------------------------------------- #
CLOTH_SIDE = 0.25  # m, square handkerchief (the arms reach a 0.25 m deep strip of the table)
CLOTH_CENTER = (0.30, 0.0)  # nominal centre on the table, m
CLOTH_JITTER_XY = 0.015  # m, uniform in [-j, j] on x and on y, per episode
CLOTH_JITTER_YAW = math.radians(10.0)  # rad, uniform in [-j, j]

# ---- action grids: index = 3 * row + col, in reading order of the head-camera image --------- #
# rows: 0 = far (image top, +x), 1 = near (image bottom); cols: 0 = robot's left (+y, image
# left), 1 = middle, 2 = robot's right (-y, image right).
PICK_INSET = 0.10
"""Pick points sit at fractions PICK_INSET and 1 - PICK_INSET (rows) and PICK_INSET, 1/2,
1 - PICK_INSET (cols) of the cloth's current bounding box on the table (particles' xy extent
widened by half a grid spacing), i.e. 10% of the box's size in from its sides: on the flat
cloth the corner picks grasp the particle one grid step diagonally in from a corner."""
PICK_CLAMP_X = (0.15, 0.45)
PICK_CLAMP_Y = (-0.25, 0.25)
"""Pick points are clamped into this box (the tool-down reach of the arm on that side at the
table) before the nearest cloth particle is grasped."""
PLACE_X = (0.40, 0.22)  # far row, near row
PLACE_Y = (0.11, 0.0, -0.11)  # left, middle, right
"""Fixed place (drop) points on the table; every one is reachable by *both* arms, tool down,
from the release height up to the carrying height."""

# ---- robot ---------------------------------------------------------------------------------- #
HEAD_PITCH = 1.04
"""HEAD_JOINT1 [rad] while observing, arms in the off pose: pitched further down than the
robot's ``observe`` keyframe, so that the cloth and the drop area are in the middle of the view
(the table x ~0.10..0.59 m)."""
HEAD_CAMERA_FOV = Nextage.VENDOR_HEAD_CAMERA_FOV
"""The vendor's fov, narrower than the robot's default, so that the cloth fills more of the
image. Override with ``sensor_configs=dict(head_camera=dict(fov=...))``."""
TOOL_DOWN_TOL = 0.005  # m, IK residual accepted as "reached"

# ---- reward --------------------------------------------------------------------------------- #
REWARD_SCALE = 5.0
SUCCESS_RED_FRACTION = 0.05
"""``success`` = red fraction above this (info only: the paper has no success flag)."""

VIDEO_FRAMES_PER_PHASE = 2
"""In render_mode="rgb_array": intermediate frames per phase of the pick-and-place (see
FlipClothEnv._step_action); the move phase gets one more."""
VIDEO_TRANSIT_FRAMES = 3
ClothDrawing = Literal["auto", "mesh", "tiles"]


def _have_cxx_compiler() -> bool:
    """A C++ compiler for torch inductor's CPU backend ($CXX or g++/c++/clang++ on PATH)."""
    cxx = os.environ.get("CXX")
    return any(shutil.which(c) for c in ([cxx] if cxx else []) + ["g++", "c++", "clang++"])


@dataclass
class _Plan:
    """One pick-and-place per env: the arm that does it and what it can reach."""

    pick_xy: torch.Tensor  # (B, 2) pick point (after clamping)
    place_xy: torch.Tensor  # (B, 2)
    particle: torch.Tensor  # (B,) long, the particle the pick grasps
    grasp_pt: torch.Tensor  # (B, 3) world position of that particle
    use_left: torch.Tensor  # (B,) bool: the left arm acts (else the right one)
    reach: torch.Tensor  # (B,) bool: the acting arm reaches the grasp point (tool down)


@register_env("FlipCloth-v0", max_episode_steps=EPISODE_STEPS)
class FlipClothEnv(DiscreteTaskEnv):
    """
    **Task Description:**
    The NEXTAGE OPEN humanoid stands at a table with a square handkerchief on it, green on top
    and red underneath, and should turn as much of it as it can red side up. It sees the 84x84
    RGB image of its head camera (arms folded up, out of view). ``Discrete(36)`` actions
    ``a = 6 * pick + place`` pick the particle under one of a 2x3 grid over the cloth's current
    bounding box and drop it on one of 2x3 fixed table points (both grids in the image's
    reading order; see ``PICK_INSET`` and ``PLACE_X``); the arm on the pick's side does it with
    tool-down IK, the other where that one cannot reach, neither where both cannot. The arm is
    drawn moving along its path only in videos (``render_mode="rgb_array"``).

    **Randomizations:**
    - the cloth's centre is jittered uniformly by +-1.5 cm in x and in y, and its yaw by
      +-10 deg, per episode. The cloth physics and the arm are deterministic.

    **Success Conditions:**
    - none in the paper; ``success = red_fraction > 0.05`` (about a diagonal fold) is reported
      in ``info`` only. Episodes are truncated after 30 actions.

    **Reward:** ``5 * red_fraction``, the share of the image's pixels that ``is_red``
    (``reward_mode="dense"``); ``"normalized_dense"`` gives ``red_fraction``; ``"sparse"``
    gives ``success`` as 0/1. Without a render
    backend ``red_fraction`` is NaN.
    """

    SUPPORTED_ROBOTS = ["nextage"]
    SUPPORTED_REWARD_MODES = ("dense", "sparse", "normalized_dense", "none")  # the first is the default
    agent: Nextage

    obs_channels = 3
    num_actions = 36
    paper_iterations = 16
    deterministic = False  # the cloth's placement is jittered at every reset
    episode_metrics = ("red_fraction",)
    exploration_metric = ("red_fraction", "max")
    reference_policies = ("random", "planner", "greedy_planner", "ceiling")
    reference_planner = "lookahead"
    reward_scale = REWARD_SCALE
    success_threshold = SUCCESS_RED_FRACTION

    def __init__(self, *args, robot_uids="nextage", control_mode="passive",
                 cloth_config: Optional[ClothConfig] = None,
                 compile_cloth: Optional[bool] = None, cloth_drawing: ClothDrawing = "auto", **kwargs):
        """``cloth_config``: the cloth (default :meth:`default_cloth_config`; its
        ``table_height``, ``table_xy`` and ``floor_height`` are set to the scene's).
        ``compile_cloth``: compile the cloth substep with TorchInductor (faster actions on CPU, where a
        substep is bound by per-op overhead, after a compile on the first action of a process;
        figures in the README's benchmarks). ``None`` (default): compile on the CPU backend where a
        C++ compiler is found (inductor needs one), not on the GPU backend (untested there);
        ``cloth_config.compile`` also forces it.
        ``cloth_drawing``: how the renderer draws the cloth: triangle meshes (the CPU backend's
        default) or one box pair per grid cell ("tiles", the GPU backend's, which works on both),
        e.g. to compare the backends with the same drawing."""
        if cloth_drawing not in get_args(ClothDrawing):
            raise ValueError(f"cloth_drawing must be one of {get_args(ClothDrawing)}, got {cloth_drawing!r}")
        self.cloth_drawing = cloth_drawing
        if robot_uids != "nextage":
            raise ValueError(f"FlipCloth-v0 supports robot_uids='nextage' only, got {robot_uids!r}")
        base = cloth_config if cloth_config is not None else self.default_cloth_config()
        self.cloth_config = replace(base, table_height=TABLE_TOP_Z, floor_height=0.0,
                                    table_xy=(TABLE_X[0], -TABLE_HALF_WIDTH, TABLE_X[1], TABLE_HALF_WIDTH))
        self._compile_request = True if base.compile else compile_cloth
        self._sensor_cache = None
        self._drawing_stale = True
        self._video_q = None
        self.kin = None
        kwargs["sensor_configs"] = self._sensor_configs_with_defaults(kwargs.get("sensor_configs"))
        super().__init__(*args, robot_uids=robot_uids, control_mode=control_mode, **kwargs)

    @staticmethod
    def _sensor_configs_with_defaults(user: Optional[dict]) -> dict:
        """The task's head-camera fov under whatever the caller passed (caller wins)."""
        configs = dict(user or {})
        uid = Nextage.HEAD_CAMERA_UID
        head = {} if "fov" in configs else dict(fov=HEAD_CAMERA_FOV)
        head.update(configs.get(uid) or {})
        configs[uid] = head
        return configs

    @staticmethod
    def default_cloth_config() -> ClothConfig:
        """The cloth used by the task: the package defaults (16x16 particles), side 0.25 m."""
        return ClothConfig(side=CLOTH_SIDE)

    # ------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        # No PhysX step is ever taken: the robot is moved kinematically, the cloth is ours.
        return SimConfig(sim_freq=100, control_freq=100)

    @property
    def _default_sensor_configs(self):
        return []  # the agent's head_camera (84x84) is the only sensor

    @property
    def _default_human_render_camera_configs(self):
        # the cloth's strip of the table and both hands, from the front right and above
        pose = sapien_utils.look_at(eye=[0.78, -0.34, 1.22], target=[0.30, 0.0, 0.80])
        return CameraConfig("render_camera", pose, 512, 512, 0.95, 0.01, 10)

    def _load_lighting(self, options: dict):
        # the lights the cloth colours were checked under (ddpp_bench.cloth.render preview)
        self.scene.set_ambient_light([0.45, 0.45, 0.45])
        self.scene.add_directional_light([0.2, 0.3, -1.0], [0.8, 0.8, 0.8])

    def _load_agent(self, options: dict):
        super()._load_agent(options, Nextage.ROOT_POSE)

    # ------------------------------------------------------------------ scene
    def _load_scene(self, options: dict):
        mat = sapien.render.RenderMaterial
        floor = self.scene.create_actor_builder()
        floor.add_box_visual(half_size=[2.0, 2.0, 0.005], material=mat(base_color=[0.35, 0.35, 0.38, 1]))
        floor.initial_pose = sapien.Pose([0.5, 0, -0.005])
        self.floor = floor.build_static(name="floor")

        table = self.scene.create_actor_builder()
        wood = mat(base_color=[0.62, 0.50, 0.36, 1])
        hx, hy, hz = (TABLE_X[1] - TABLE_X[0]) / 2, TABLE_HALF_WIDTH, TABLE_THICKNESS / 2
        table.add_box_visual(pose=sapien.Pose([0, 0, -hz]), half_size=[hx, hy, hz], material=wood)
        leg_h = (TABLE_TOP_Z - TABLE_THICKNESS) / 2
        for sx in (-1, 1):
            for sy in (-1, 1):
                table.add_box_visual(
                    pose=sapien.Pose([sx * (hx - 0.04), sy * (hy - 0.04), -TABLE_THICKNESS - leg_h]),
                    half_size=[0.02, 0.02, leg_h], material=wood)
        table.initial_pose = sapien.Pose([(TABLE_X[0] + TABLE_X[1]) / 2, 0, TABLE_TOP_Z])
        self.table = table.build_static(name="table")

        # the cloth is built here, not in _after_reconfigure: its drawing (built from it) is
        # actors, which must be in the scene before ManiSkill sets the scene up
        compile_cloth = self._compile_request
        if compile_cloth is None:
            compile_cloth = torch.device(self.device).type == "cpu" and _have_cxx_compiler()
        self.cloth_config = replace(self.cloth_config, compile=bool(compile_cloth))
        self.cloth = Cloth(self.cloth_config, num_envs=self.num_envs, device=self.device)
        self._can_render = render_utils.can_render(self._render_device)
        self.cloth_renderer = (make_cloth_renderer(self.scene, self.cloth, self.cloth_drawing)
                               if self._can_render else None)

    def _after_reconfigure(self, options: dict):
        """The action grids and poses as tensors on the env's device, and the arm IK."""
        with torch.device(self.device):
            self._place_xy = torch.tensor([[x, y] for x in PLACE_X for y in PLACE_Y])
            f_lo, f_hi = PICK_INSET, 1.0 - PICK_INSET
            self._pick_frac = torch.tensor([[fx, fy] for fx in (f_hi, f_lo) for fy in (f_hi, 0.5, f_lo)])
            self._clamp_lo = torch.tensor([PICK_CLAMP_X[0], PICK_CLAMP_Y[0]])
            self._clamp_hi = torch.tensor([PICK_CLAMP_X[1], PICK_CLAMP_Y[1]])
            self._root = torch.tensor([0.0, 0.0, ROOT_Z])
            self._observe_qpos = torch.as_tensor(
                Nextage.qpos_from_joints({"HEAD_JOINT1": HEAD_PITCH}, base="observe"))
        if self.kin is None or self.kin.device != torch.device(self.device):
            self.kin = NextageKinematics(device=self.device)
            for side in ("left", "right"):  # build the IK seed tables now, not on the first action
                self._ik(torch.tensor([[0.3, 0.0, TABLE_TOP_Z + 0.05]], device=self.device), side)
        self._arm_idx = {s: torch.tensor(Nextage.arm_qpos_index(s), device=self.device)
                         for s in ("left", "right")}

    # ------------------------------------------------------------------ episodes
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        n = len(env_idx)
        with torch.device(self.device):
            # ManiSkill pushes the batched writes to the GPU after _initialize_episode
            self._write_qpos(self._observe_qpos.expand(n, -1).clone(), push=False)
            rng = self._batched_episode_rng[env_idx.cpu().numpy()]
            u = torch.as_tensor(np.asarray(rng.uniform(-1.0, 1.0, size=(3,))), dtype=torch.float32)
            u = u.reshape(n, 3).to(self.device)
            center = torch.tensor(CLOTH_CENTER) + CLOTH_JITTER_XY * u[:, :2]
            yaw = CLOTH_JITTER_YAW * u[:, 2]
        self.cloth.reset(env_idx=env_idx, center_xy=center, yaw=yaw)
        self._state_changed()

    def _write_qpos(self, qpos: torch.Tensor, push: bool = True):
        """Kinematic robot pose write (batched), pushed to PhysX on the GPU backend (see
        ``_sync_cloth_drawing`` for the cloth)."""
        self.agent.robot.set_qpos(qpos)
        self.agent.robot.set_qvel(torch.zeros_like(qpos))
        if push:
            push_qpos_to_gpu(self, qvel=True)

    def _state_changed(self):
        """The cloth or the robot moved: the drawing and the cached observation are stale."""
        self._drawing_stale = True
        self._sensor_cache = None

    def _sync_cloth_drawing(self):
        """Redraw the cloth from its particles before a render, if it moved. On the GPU
        backend always: every ``_gpu_fetch_all`` (ours, ManiSkill's, RecordEpisode's
        ``render_substeps`` hook) rewrites the tile poses from PhysX's stale copy."""
        if self.cloth_renderer is not None and (self._drawing_stale or self.gpu_sim_enabled):
            self.cloth_renderer.update(self.cloth)
        self._drawing_stale = False

    # ------------------------------------------------------------------ action grids
    def pick_points(self) -> torch.Tensor:
        """(B, 6, 2) world xy of the 2x3 pick grid over the cloth's current bounding box
        (clamped into the pick reach box), in action order."""
        bb = self.cloth.bounding_box_xy()  # (B, 4) xmin ymin xmax ymax
        lo, size = bb[:, None, :2], (bb[:, 2:] - bb[:, :2])[:, None]
        pts = lo + self._pick_frac[None] * size
        return torch.minimum(torch.maximum(pts, self._clamp_lo), self._clamp_hi)

    def place_points(self) -> torch.Tensor:
        """(6, 2) world xy of the fixed place grid, in action order."""
        return self._place_xy.clone()

    def _ik(self, world_pts: torch.Tensor, side: str, q_init=None):
        """Tool-down IK for world points (M, 3): arm angles (M, 6) and residuals (M,)."""
        q, pos_err, axis_err = self.kin.ik(world_pts - self._root, side, q_init=q_init,
                                           return_error=True)
        return q.float(), torch.maximum(pos_err, axis_err * 0.1)

    def _plan(self, actions: torch.Tensor) -> _Plan:
        B = self.num_envs
        ar = torch.arange(B, device=self.device)
        pick_xy = self.pick_points()[ar, actions // 6]
        place_xy = self._place_xy[actions % 6]
        particle = self.cloth.nearest_particle(pick_xy)
        grasp_pt = self.cloth.pos[ar, particle].clone()
        carry_z = torch.full_like(grasp_pt[:, :1], TABLE_TOP_Z + self.cloth_config.lift)
        lifted = torch.cat([grasp_pt[:, :2], carry_z], 1)
        pts = torch.stack([grasp_pt, lifted], 1)  # (B, 2, 3)
        # the arm on the pick's side (y >= 0: left); the other arm only where that one fails
        use_left = grasp_pt[:, 1] >= 0
        reach = self._reaches(pts, use_left)
        if not bool(reach.all()):
            other = self._reaches(pts, ~use_left)
            switch = ~reach & other
            use_left = use_left ^ switch
            reach = reach | other
        return _Plan(pick_xy, place_xy, particle, grasp_pt, use_left, reach)

    def _reaches(self, pts: torch.Tensor, left: torch.Tensor) -> torch.Tensor:
        """(B,) bool: the left (``left``) or right arm reaches all points ``pts`` (B, P, 3)
        tool down within TOOL_DOWN_TOL, inside the joint limits."""
        B, P = pts.shape[:2]
        ok = torch.zeros(B, dtype=torch.bool, device=self.device)
        for side, rows in (("left", left), ("right", ~left)):
            if self.num_envs == 1:  # CPU: no boolean indexing, one IK call
                if bool(rows[0]):
                    ok = (self._ik(pts[0], side)[1] < TOOL_DOWN_TOL).all().reshape(1)
                continue
            sel = pts[rows]
            if len(sel):
                _, err = self._ik(sel.reshape(-1, 3), side)
                ok[rows] = (err.view(-1, P) < TOOL_DOWN_TOL).all(1)
        return ok

    # ------------------------------------------------------------------ stepping
    def _step_action(self, action):
        actions = validate_discrete_actions(action, self.num_actions, self.num_envs, self.device)
        plan = self._plan(actions)
        self.last_plan = plan
        video = self.render_mode == "rgb_array" and self._can_render
        callback = None
        if video:
            self._video_q = None
            self._video_transit(plan, to_observe=False)
            callback = self._video_callback()
        # start from fresh self-collision candidates (load_state_dict rebuilds them), so that an
        # action is a function of the cloth's (pos, vel) alone: set_state_dict round trips and
        # replays then repeat exactly
        self.cloth.load_state_dict(self.cloth.state_dict())
        result = self.cloth.pick_and_place(plan.pick_xy, plan.place_xy, env_mask=plan.reach,
                                           callback=callback)
        self.last_pick_place = result
        if video:
            self._video_transit(plan, to_observe=True)
            # both arms back in the off pose (the kinematic state that matters for the image)
            self._write_qpos(self._observe_qpos.expand(self.num_envs, -1).clone())
        self._state_changed()
        return actions

    # ---- videos: the arm along its tool-down IK path (render_mode="rgb_array" only) ----
    def _arm_qpos(self, world_pts: torch.Tensor, plan: _Plan) -> torch.Tensor:
        """Full robot qpos (B, 15): the acting arm's tool tip at ``world_pts`` (B, 3), the
        other arm in the off pose (IK warm-started from the previous video frame)."""
        qpos = self._observe_qpos.expand(self.num_envs, -1).clone()
        prev = self._video_q or {}
        sols = {}
        for side in ("left", "right"):
            sols[side], _ = self._ik(world_pts, side, q_init=prev.get(side))
        self._video_q = sols
        q_arm = torch.where(plan.use_left[:, None], sols["left"], sols["right"])
        for side, use in (("left", plan.use_left), ("right", ~plan.use_left)):
            idx = self._arm_idx[side]
            qpos[:, idx] = torch.where(use[:, None], q_arm, qpos[:, idx])
        return qpos

    def _video_frame(self, qpos: torch.Tensor):
        self._write_qpos(qpos)
        self._state_changed()
        # RecordEpisode(render_substeps=True) hooks this to capture a frame (env.render())
        self._after_simulation_step()

    def _video_transit(self, plan: _Plan, to_observe: bool):
        """Joint-space move between the off pose and the arm above the pick (or the place)."""
        cfg = self.cloth_config
        z = TABLE_TOP_Z + cfg.lift
        if to_observe:
            above = torch.cat([plan.place_xy, torch.full_like(plan.place_xy[:, :1], z)], 1)
        else:
            above = torch.cat([plan.grasp_pt[:, :2], torch.full_like(plan.grasp_pt[:, :1], z)], 1)
        q_above = self._arm_qpos(above, plan)
        q_obs = self._observe_qpos.expand(self.num_envs, -1)
        n = VIDEO_TRANSIT_FRAMES
        for k in range(1, n + 1):
            t = 0.5 - 0.5 * math.cos(math.pi * k / (n + 1))
            a, b = (q_above, q_obs) if to_observe else (q_obs, q_above)
            self._video_frame(a + (b - a) * t)
        if to_observe:
            self._video_q = None

    def _video_callback(self):
        cfg = self.cloth_config
        counts = dict(approach=cfg.approach_points, lift=cfg.lift_substeps, move=cfg.move_substeps,
                      lower=cfg.lower_substeps, settle=cfg.settle_substeps)
        frames = dict(approach=VIDEO_FRAMES_PER_PHASE, lift=VIDEO_FRAMES_PER_PHASE,
                      move=VIDEO_FRAMES_PER_PHASE + 1, lower=VIDEO_FRAMES_PER_PHASE,
                      settle=VIDEO_FRAMES_PER_PHASE)
        stride = {p: max(1, counts[p] // max(1, frames[p])) for p in counts}
        plan = self.last_plan

        def callback(grip: torch.Tensor, phase: str, k: int):
            if k % stride[phase] == 0 or k == counts[phase]:
                self._video_frame(self._arm_qpos(grip, plan))

        return callback

    # ------------------------------------------------------------------ observation / reward
    def _get_obs_sensor_data(self, apply_texture_transforms: bool = True) -> dict:
        # one render per state: evaluate() (the reward) and get_obs() share it
        if self._sensor_cache is None:
            self._sync_cloth_drawing()
            self._sensor_cache = super()._get_obs_sensor_data(apply_texture_transforms)
        return self._sensor_cache

    def render(self):
        self._sync_cloth_drawing()
        return super().render()

    def render_rgb_array(self, camera_name: Optional[str] = None):
        self._sync_cloth_drawing()
        return super().render_rgb_array(camera_name)

    def head_camera_rgb(self) -> Optional[torch.Tensor]:
        """(B, 84, 84, 3) uint8 image of the head camera in the current state (None without a
        render backend)."""
        if not self._can_render:
            return None
        uid = Nextage.HEAD_CAMERA_UID
        if self.obs_mode_struct.visual.rgb:
            return self._get_obs_sensor_data()[uid]["rgb"]
        if self._sensor_cache is None:  # non-image obs mode: render just the camera's colour
            self._sync_cloth_drawing()
            self.scene.update_render(update_sensors=True, update_human_render_cameras=False)
            cam = self.scene.sensors[uid]
            cam.capture()
            rgb = cam.get_obs(rgb=True, depth=False, position=False, segmentation=False)
            self._sensor_cache = {uid: rgb}
        return self._sensor_cache[uid]["rgb"]

    def show_solved_state(self) -> None:
        """Every env's cloth turned over on its own footprint (its columns mirrored, so its
        triangles face down: the red side up), at rest: the state a perfect flip leaves."""
        cloth, R = self.cloth, self.cloth.R
        cloth.pos = cloth.pos.view(cloth.B, R, R, 3).flip(2).reshape(cloth.B, R * R, 3).clone()
        cloth.vel = torch.zeros_like(cloth.vel)
        self._state_changed()

    def evaluate(self) -> dict[str, Any]:
        rgb = self.head_camera_rgb()
        if rgb is None:
            red = torch.full((self.num_envs,), float("nan"), device=self.device)
        else:
            red = is_red(rgb).float().mean(dim=(1, 2)).to(self.device)
        return dict(red_fraction=red, success=red > self.success_threshold)

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.reward_scale * info["red_fraction"]

    @classmethod
    def step_reward_range(cls) -> tuple[float, float]:
        return 0.0, cls.reward_scale  # the red fraction's [0, 1], scaled

    def compute_sparse_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return info["red_fraction"]  # the dense reward over its scale, in [0, 1]

    def _get_obs_extra(self, info: dict):
        return dict()

    # ------------------------------------------------------------------ state
    def get_state_dict(self):
        """ManiSkill's sim state (the robot's qpos) plus what the task keeps itself: the cloth
        (particle positions, velocities, the grasped particle and the gripper) and the
        episode's step count (the time limit truncates on it). Restoring it with
        :meth:`set_state_dict` and repeating an action repeats its observation and reward
        exactly (no step draws random numbers): a planner's copy of the env."""
        state = super().get_state_dict()
        state["cloth"] = {k: v.reshape(self.num_envs, -1).clone()
                          for k, v in self.cloth.state_dict().items()}
        state["elapsed_steps"] = self._elapsed_steps.reshape(self.num_envs, 1).clone()
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor = None):
        state = dict(state)
        cloth = state.pop("cloth", None)
        elapsed = state.pop("elapsed_steps", None)
        super().set_state_dict(state, env_idx)
        rows = slice(None) if env_idx is None else torch.as_tensor(env_idx, device=self.device)
        if cloth is not None:
            merged = self.cloth.state_dict()
            for key, value in merged.items():
                value[rows] = torch.as_tensor(cloth[key], device=self.device).reshape(-1, *value.shape[1:])
            self.cloth.load_state_dict(merged)
        if elapsed is not None:
            self._elapsed_steps[rows] = torch.as_tensor(elapsed, device=self.device).reshape(-1).to(
                self._elapsed_steps.dtype)
        self._state_changed()
