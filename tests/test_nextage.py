"""NEXTAGE model, kinematics and ManiSkill agent (ddpp_bench.robots)."""

from __future__ import annotations

import csv
import importlib.util
import math
import socket
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch

from ddpp_bench.robots.kinematics import HOME_LARM, HOME_RARM, NEXTAGE_URDF, NextageKinematics

ASSETS = NEXTAGE_URDF.parent
TABLE_TOP = -0.195  # WAIST z of the table top (0.775 m above the floor)
SIDE_SIGN = {"left": 1.0, "right": -1.0}


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def kin():
    return NextageKinematics()


def _csv_joints():
    with open(ASSETS / "nextage_joints.csv", newline="") as f:
        return {r["joint"]: r for r in csv.DictReader(f) if r["type"] == "revolute"}


def _urdf_joints():
    root = ET.parse(NEXTAGE_URDF).getroot()
    return {j.get("name"): j for j in root.findall("joint")}


# ---------------------------------------------------------------------------------------- #
# URDF
# ---------------------------------------------------------------------------------------- #
def test_urdf_joints_equal_csv():
    csv_j, urdf_j = _csv_joints(), _urdf_joints()
    assert len(csv_j) == 15
    revolute = {n for n, j in urdf_j.items() if j.get("type") == "revolute"}
    assert revolute == set(csv_j)
    for name, row in csv_j.items():
        j = urdf_j[name]
        lim = j.find("limit")
        assert float(lim.get("lower")) == float(row["lower_rad"]), name
        assert float(lim.get("upper")) == float(row["upper_rad"]), name
        assert float(lim.get("velocity")) == float(row["velocity_limit"]), name
        assert float(lim.get("effort")) == float(row["effort_limit"]), name
        assert j.find("parent").get("link") == row["parent_link"]
        assert j.find("child").get("link") == row["child_link"]
        o = j.find("origin")
        np.testing.assert_array_equal(np.fromstring(o.get("xyz"), sep=" "), np.fromstring(row["origin_xyz"], sep=" "))
        np.testing.assert_array_equal(np.fromstring(o.get("rpy"), sep=" "), np.fromstring(row["origin_rpy"], sep=" "))
        np.testing.assert_array_equal(np.fromstring(j.find("axis").get("xyz"), sep=" "), np.fromstring(row["axis"], sep=" "))


def test_kinematic_limits_equal_csv(kin):
    csv_j = _csv_joints()
    for side in ("left", "right"):
        lo, hi = kin.joint_limits(side)
        for i, name in enumerate(kin.joint_names["LARM" if side == "left" else "RARM"]):
            assert lo[i].item() == pytest.approx(float(csv_j[name]["lower_rad"]), abs=1e-12)
            assert hi[i].item() == pytest.approx(float(csv_j[name]["upper_rad"]), abs=1e-12)


def test_urdf_is_generated_primitive_only():
    spec = importlib.util.spec_from_file_location("nextage_build_urdf", ASSETS / "build_urdf.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = NEXTAGE_URDF.read_text()
    assert mod.build() == text, "nextage.urdf is stale: run python ddpp_bench/assets/nextage/build_urdf.py"
    assert "<mesh" not in text
    root = ET.fromstring(text)
    links = {link.get("name"): link for link in root.findall("link")}
    assert root.findall("link")[0].get("name") == "WAIST"
    for name in ("LARM_tool_tip", "RARM_tool_tip", "CAMERA_HEAD_L_mount", "CAMERA_HEAD_R_mount"):
        assert name in links
    # every body link has matching visual and collision primitives
    for name, link in links.items():
        assert len(link.findall("visual")) == len(link.findall("collision")), name
    assert len(links["RARM_JOINT5_Link"].findall("visual")) == 5  # flange, changer, chuck + 2 fingers


# ---------------------------------------------------------------------------------------- #
# forward kinematics
# ---------------------------------------------------------------------------------------- #
@pytest.mark.parametrize("side", ["left", "right"])
def test_fk_home(kin, side):
    home = torch.tensor(HOME_LARM if side == "left" else HOME_RARM)
    j5 = kin.fk(home, side, frame="joint5")[0].double()
    expected = torch.tensor([0.3256, SIDE_SIGN[side] * 0.1824, 0.0676], dtype=torch.float64)
    assert torch.allclose(j5[:3, 3], expected, atol=2e-3), j5[:3, 3]
    down = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    tool = kin.tool_axis(j5)
    assert math.acos(min(1.0, float(tool @ down))) < math.radians(0.5)
    tip = kin.fk(home, side)[0].double()
    assert torch.allclose(tip[:3, 3], j5[:3, 3] + 0.199 * tool, atol=1e-9)
    assert tip[2, 3].item() == pytest.approx(-0.131, abs=2e-3)  # ~0.84 m above the floor


@pytest.mark.parametrize("mount", ["CAMERA_HEAD_R_mount", "CAMERA_HEAD_L_mount"])
def test_head_pitch_looks_at_the_work_area(mount):
    """HEAD_JOINT1 > 0 pitches the head down; at HEAD_PITCH_TABLE the camera's optical axis
    (+x of the mount) hits the table top near the middle of the x 0.25..0.55 work area, and
    the four corners (0.25|0.55, +-0.25) lie inside the square HEAD_CAMERA_FOV view."""
    import pytorch_kinematics as pk

    from ddpp_bench.robots.nextage import HEAD_CAMERA_FOV, HEAD_PITCH_TABLE

    chain = pk.build_serial_chain_from_urdf(NEXTAGE_URDF.read_bytes(), mount, "WAIST").to(dtype=torch.float64)
    assert chain.get_joint_parameter_names() == ["CHEST_JOINT0", "HEAD_JOINT0", "HEAD_JOINT1"]
    level, pitched = chain.forward_kinematics(
        torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, HEAD_PITCH_TABLE]], dtype=torch.float64)
    ).get_matrix()
    # vendor pose at zero head: (0.060, -+0.070, 0.6645) in WAIST, looking 15 deg down
    assert level[:3, 3].tolist() == pytest.approx([0.059959, 0.069754 * (1 if "_L_" in mount else -1), 0.6645], abs=1e-4)
    assert math.degrees(math.asin(-level[2, 0])) == pytest.approx(15.0, abs=0.2)
    assert -pitched[2, 0] > -level[2, 0] + 0.5  # pitched down
    p, d = pitched[:3, 3], pitched[:3, 0]
    hit = p + (TABLE_TOP - p[2]) / d[2] * d
    assert hit[0].item() == pytest.approx(0.40, abs=0.03) and abs(hit[1].item()) < 0.02
    half = math.tan(HEAD_CAMERA_FOV / 2)
    for x in (0.25, 0.55):
        for y in (-0.25, 0.25):
            v = torch.tensor([x, y, TABLE_TOP], dtype=torch.float64) - p
            local = pitched[:3, :3].T @ v  # camera axes: x forward, y left, z up
            assert abs(local[1] / local[0]) < half and abs(local[2] / local[0]) < half, (x, y)


def test_fast_chain_matches_pytorch_kinematics(kin):
    g = torch.Generator().manual_seed(0)
    for side, arm in (("left", "LARM"), ("right", "RARM")):
        lo, hi = kin.joint_limits(side)
        q = lo + (hi - lo) * torch.rand(64, 6, generator=g, dtype=torch.float64)
        chest = torch.rand(64, generator=g, dtype=torch.float64) - 0.5
        m = kin.fk(q, side, chest=chest)
        p, R, _, _ = kin._chain[arm].fk(torch.cat([chest[:, None], q], 1))
        assert torch.allclose(m[:, :3, 3], p, atol=1e-12)
        assert torch.allclose(m[:, :3, :3], R, atol=1e-12)


# ---------------------------------------------------------------------------------------- #
# inverse kinematics
# ---------------------------------------------------------------------------------------- #
def _grid(xs, ys, heights):
    return torch.cartesian_prod(
        torch.tensor(xs, dtype=torch.float64),
        torch.tensor(ys, dtype=torch.float64),
        torch.tensor([TABLE_TOP + h for h in heights], dtype=torch.float64),
    )


def _check_ik(kin, side, pts):
    q, pos_err, axis_err = kin.ik(pts, side, return_error=True)
    lo, hi = kin.joint_limits(side)
    inside = ((q >= lo - 1e-9) & (q <= hi + 1e-9)).all(1)
    # independent check of the solution with pytorch_kinematics' forward kinematics
    tip = kin.fk(q, side)
    fk_err = (tip[:, :3, 3] - pts).norm(dim=1)
    down = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
    fk_axis = torch.arccos((kin.tool_axis(tip) @ down).clamp(-1, 1))
    ok = inside & (fk_err < 5e-3) & (fk_axis < 0.01)
    assert torch.allclose(fk_err, pos_err, atol=1e-9)
    return ok, q, fk_err, fk_axis


@pytest.mark.parametrize("side", ["left", "right"])
def test_ik_reaches_table_grid_own_side(kin, side):
    """The arm on the point's side (and y = 0) reaches x 0.25..0.45 at every height from
    tabletop +0.01 to +0.15 with the tool straight down, within 5 mm and inside the limits."""
    s = SIDE_SIGN[side]
    pts = _grid([0.25, 0.30, 0.35, 0.40, 0.45], [s * y for y in (0.0, 0.05, 0.10, 0.15, 0.20, 0.25)],
                [0.01, 0.05, 0.10, 0.15])
    ok, q, err, axis = _check_ik(kin, side, pts)
    assert ok.all(), pts[~ok]
    assert err.max() < 1e-4  # converged, not merely within 5 mm
    assert axis.max() < 1e-4
    # the yaw default keeps the hand heading of the home pose
    assert kin.hand_yaw(q, side).abs().max() < 1e-4


@pytest.mark.parametrize("side", ["left", "right"])
def test_ik_reach_boundary(kin, side):
    """x = 0.50 is out of reach with the tool down 1 cm above the table, reachable 10-15 cm up."""
    s = SIDE_SIGN[side]
    ys = [s * y for y in (0.0, 0.05, 0.10, 0.15, 0.20, 0.25)]
    low, _, _, _ = _check_ik(kin, side, _grid([0.50], ys, [0.01]))
    assert not low.any()
    high, _, _, _ = _check_ik(kin, side, _grid([0.50], ys, [0.10, 0.15]))
    assert high.all()


@pytest.mark.parametrize("side", ["left", "right"])
def test_ik_other_side(kin, side):
    """Across the midline, 1 cm above the table, the arm reaches (0.40, -+0.10) and
    (0.30, -+0.20) but neither (0.45, -+0.10) nor (0.40, -+0.20) (the measured region is in
    the docstring of ddpp_bench.robots.kinematics)."""
    s = -SIDE_SIGN[side]
    h = TABLE_TOP + 0.01
    pts = torch.tensor([[0.40, 0.10 * s, h], [0.30, 0.20 * s, h], [0.45, 0.10 * s, h], [0.40, 0.20 * s, h]],
                       dtype=torch.float64)
    ok, _, _, _ = _check_ik(kin, side, pts)
    assert ok.tolist() == [True, True, False, False]
    assert kin.reachable(pts, side).tolist() == [True, True, False, False]


def test_ik_yaw_and_determinism(kin):
    pts = _grid([0.30, 0.40], [0.05, 0.15], [0.02, 0.12])
    yaw = torch.linspace(-1.5, 1.5, len(pts), dtype=torch.float64)
    q1 = kin.ik(pts, "left", yaw=yaw)
    q2 = kin.ik(pts.clone(), "left", yaw=yaw)
    assert torch.equal(q1, q2)
    assert torch.allclose(kin.hand_yaw(q1, "left"), yaw, atol=1e-4)
    # a supplied q_init and float32 targets work too; the result has the targets' dtype
    q3 = kin.ik(pts.float(), "left", q_init=kin.home("left"))
    assert q3.dtype == torch.float32
    assert (kin.fk(q3, "left")[:, :3, 3] - pts.float()).norm(dim=1).max() < 1e-4


def test_ik_position_only_and_chest(kin):
    pts = _grid([0.35], [0.10], [0.05, 0.10])
    q, err, _ = kin.ik(pts, "left", tool_down=False, return_error=True)
    assert err.max() < 1e-4
    chest = torch.tensor([0.2, -0.2], dtype=torch.float64)
    q, err, axis = kin.ik(pts, "left", chest=chest, return_error=True)
    assert err.max() < 1e-4 and axis.max() < 1e-4
    tip = kin.fk(q, "left", chest=chest)
    assert (tip[:, :3, 3] - pts).norm(dim=1).max() < 1e-4


# ---------------------------------------------------------------------------------------- #
# ManiSkill agent
# ---------------------------------------------------------------------------------------- #
@pytest.fixture(scope="module")
def probe_env():
    """A bare CPU scene with the NEXTAGE, a light and a table-coloured floor, network blocked."""
    real_connect, real_create = socket.socket.connect, socket.create_connection

    def no_network(*args, **kwargs):
        raise AssertionError(f"network access attempted: {args[1:] or kwargs}")

    socket.socket.connect = no_network
    socket.create_connection = no_network
    try:
        import gymnasium as gym
        import sapien
        from mani_skill.envs.sapien_env import BaseEnv
        from mani_skill.utils.registration import REGISTERED_ENVS, register_env

        from ddpp_bench.robots import Nextage

        env_id = "NextageProbeTest-v0"
        if env_id not in REGISTERED_ENVS:

            @register_env(env_id, max_episode_steps=10)
            class _Probe(BaseEnv):
                SUPPORTED_REWARD_MODES = ["none"]

                def __init__(self, *args, **kwargs):
                    super().__init__(*args, robot_uids="nextage", **kwargs)

                @property
                def _default_sensor_configs(self):
                    return []

                def _load_agent(self, options):
                    super()._load_agent(options, Nextage.ROOT_POSE)

                def _load_lighting(self, options):
                    self.scene.set_ambient_light([0.5, 0.5, 0.5])
                    self.scene.add_directional_light([0.3, 0.2, -1.0], [0.8, 0.8, 0.8])

                def _load_scene(self, options):
                    b = self.scene.create_actor_builder()
                    b.add_box_visual(half_size=[0.45, 0.45, 0.02],
                                     material=sapien.render.RenderMaterial(base_color=[0.6, 0.45, 0.3, 1]))
                    b.initial_pose = sapien.Pose(p=[0.65, 0.0, 0.755])
                    b.build_kinematic(name="table")

                def _initialize_episode(self, env_idx, options):
                    kf = self.agent.keyframes["observe"]
                    self.agent.robot.set_qpos(torch.as_tensor(kf.qpos)[None])

                def evaluate(self):
                    return {}

                def _get_obs_extra(self, info):
                    return {}

        env = gym.make(env_id, obs_mode="rgb", sim_backend="cpu", render_backend="cpu",
                       control_mode="passive", sensor_configs=dict(shader_pack="default"))
        obs, _ = env.reset(seed=0)
        yield env, obs
        env.close()
    finally:
        socket.socket.connect, socket.create_connection = real_connect, real_create


def test_agent_loads_and_keyframes_round_trip(probe_env):
    env, _ = probe_env
    from ddpp_bench.robots import Nextage

    agent = env.unwrapped.agent
    assert isinstance(agent, Nextage) and agent.uid == "nextage"
    robot = agent.robot
    assert [j.name for j in robot.active_joints] == Nextage.QPOS_JOINT_NAMES
    assert sorted(Nextage.CONTROL_JOINT_NAMES) == sorted(Nextage.QPOS_JOINT_NAMES)
    assert robot.pose.p[0].tolist() == pytest.approx([0.0, 0.0, 0.97], abs=1e-6)
    # joint limits in the simulator equal the CSV
    csv_j = _csv_joints()
    lim = robot.get_qlimits()[0].numpy()
    for i, name in enumerate(Nextage.QPOS_JOINT_NAMES):
        assert lim[i].tolist() == pytest.approx([float(csv_j[name]["lower_rad"]), float(csv_j[name]["upper_rad"])], abs=1e-6)
    for name, kf in Nextage.keyframes.items():
        robot.set_qpos(torch.as_tensor(kf.qpos)[None])
        assert torch.allclose(robot.get_qpos()[0], torch.as_tensor(kf.qpos), atol=1e-6), name
    home = torch.as_tensor(Nextage.keyframes["home"].qpos)
    arm_r = home[Nextage.arm_qpos_index("right")].tolist()
    assert arm_r == pytest.approx(list(HOME_RARM), abs=1e-6)
    assert home[Nextage.qpos_index(["HEAD_JOINT1"])].item() == 0.0
    look = torch.as_tensor(Nextage.keyframes["look_table"].qpos)
    assert look[Nextage.qpos_index(["HEAD_JOINT1"])].item() == pytest.approx(Nextage.HEAD_PITCH_TABLE)


def test_agent_tool_tips_match_kinematics(probe_env, kin):
    env, _ = probe_env
    from ddpp_bench.robots import Nextage

    agent = env.unwrapped.agent
    agent.robot.set_qpos(torch.as_tensor(Nextage.keyframes["home"].qpos)[None])
    for side in ("left", "right"):
        target = torch.tensor([[0.38, SIDE_SIGN[side] * 0.12, TABLE_TOP + 0.03]], dtype=torch.float64)
        q_arm = kin.ik(target, side).float()
        qpos = agent.robot.get_qpos().clone()
        qpos[0, Nextage.arm_qpos_index(side)] = q_arm[0]
        agent.robot.set_qpos(qpos)
        tip = agent.tool_tip_pose(side)
        want = target[0].float() + torch.tensor([0.0, 0.0, Nextage.ROOT_HEIGHT])
        assert torch.allclose(tip.p[0], want, atol=1e-4), (side, tip.p, want)


def test_agent_controllers_and_camera(probe_env):
    env, obs = probe_env
    from ddpp_bench.robots import Nextage

    agent = env.unwrapped.agent
    assert set(agent.supported_control_modes) == {"pd_joint_pos", "pd_joint_delta_pos", "passive"}
    assert env.action_space.shape == (0,)
    rgb = obs["sensor_data"][Nextage.HEAD_CAMERA_UID]["rgb"]
    assert tuple(rgb.shape) == (1, 84, 84, 3)
    img = rgb[0].numpy().astype(np.float32)
    assert img.std() > 5.0  # not a blank frame
    # the observe pose looks at the table: the middle of the image is table-coloured (brownish)
    mid = img[30:55, 30:55].reshape(-1, 3).mean(0)
    assert mid[0] > mid[2] + 20, mid
    assert agent.head_camera_link.name == Nextage.HEAD_CAMERA_MOUNT
    # the simulator's camera mount pose equals the URDF chain's (observe keyframe, root at 0.97)
    import pytorch_kinematics as pk

    chain = pk.build_serial_chain_from_urdf(NEXTAGE_URDF.read_bytes(), Nextage.HEAD_CAMERA_MOUNT, "WAIST")
    m = chain.forward_kinematics(torch.tensor([[0.0, 0.0, Nextage.HEAD_PITCH_TABLE]])).get_matrix()[0]
    agent.robot.set_qpos(torch.as_tensor(Nextage.keyframes["observe"].qpos)[None])
    pose = agent.head_camera_link.pose.to_transformation_matrix()[0]
    assert torch.allclose(pose[:3, 3], m[:3, 3] + torch.tensor([0.0, 0.0, 0.97]), atol=1e-4)
    assert torch.allclose(pose[:3, :3], m[:3, :3], atol=1e-4)
