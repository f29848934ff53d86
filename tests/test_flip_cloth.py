"""FlipCloth-v0: reach of the action grids, cloth physics, the fold, the reward, the arm's path,
determinism and API conformance.

Two env instances are shared by the whole module (both built with the network blocked): the
agent-facing ``make_env`` one and a ``gym.make(..., render_mode="rgb_array")`` one.
"""

import dataclasses
import socket

import gymnasium as gym
import numpy as np
import pytest
import sapien
import torch

from ddpp_bench.evidence import reference
from ddpp_bench.envs import make_env
from ddpp_bench.tasks import task_class
from ddpp_bench.io import atomic_write_csv, read_csv
from ddpp_bench.reference_table import load_reference, planner_plan
from ddpp_bench.robots import Nextage, NextageKinematics
from ddpp_bench.tasks import flip_cloth as fc

TASK = "FlipCloth-v0"
WAIST_Z = Nextage.ROOT_HEIGHT
FOLD = 6 * 5 + 0  # pick 5 (near-right corner of the flat cloth) -> place 0 (far-left)
UNFOLD_PLACE = 5  # near-right place point


def independent_red_fraction(obs: torch.Tensor) -> np.ndarray:
    """Red pixel fraction of (B, 3, H, W) uint8 images, re-implemented from the documented rule
    (R > 120, R > 2 G, R > 2 B on 0..255), in integer arithmetic."""
    img = obs.numpy().astype(np.int64)
    r, g, b = img[:, 0], img[:, 1], img[:, 2]
    red = (r > 120) & (r > 2 * g) & (r > 2 * b)
    return red.reshape(len(img), -1).mean(1)


def _no_network(*args, **kwargs):
    raise AssertionError(f"network access attempted: {args[1:] or kwargs}")


@pytest.fixture(scope="module")
def envs():
    """(make_env env, gym.make rgb_array env), both created and reset with sockets blocked."""
    mp = pytest.MonkeyPatch()
    mp.setattr(socket.socket, "connect", _no_network)
    mp.setattr(socket, "create_connection", _no_network)
    try:
        agent_env = make_env(TASK, seed=0, sim_backend="cpu")
        agent_env.reset()
        video_env = gym.make(TASK, obs_mode="rgb", sim_backend="cpu", render_backend="cpu",
                             render_mode="rgb_array",
                             human_render_camera_configs=dict(width=64, height=64))
        video_env.reset(seed=0)
        agent_env.step(torch.tensor([FOLD]))  # a first action, still offline
    finally:
        mp.undo()
    yield agent_env, video_env
    agent_env.close()
    video_env.close()


@pytest.fixture(scope="module")
def kin():
    return NextageKinematics()


def _arm_checks(kin, side, q, target_waist):
    """Independent check of an IK solution: FK (pytorch_kinematics) puts the tool tip within
    5 mm of the target, the tool points down, and q is inside the URDF limits."""
    pose = kin.fk(q.double(), side)
    err = (pose[:, :3, 3] - target_waist.double()).norm(dim=1)
    down = -pose[:, :3, 0]  # tool axis = -x of the tool frame
    lo, hi = kin.joint_limits(side)
    assert (err < 0.005).all(), (side, err, target_waist)
    assert (down[:, 2] < -0.999).all(), (side, down)
    assert ((q.double() >= lo - 1e-6) & (q.double() <= hi + 1e-6)).all(), (side, q)


# ------------------------------------------------------------------------------ API ----
def test_spaces_obs_and_spec(envs):
    agent_env, video_env = envs
    assert agent_env.num_actions == 36 and agent_env.obs_shape == (3, 84, 84)
    obs, info = agent_env.reset(seed=3)
    assert obs.dtype == torch.uint8 and obs.shape == (1, 3, 84, 84)
    assert set(info) >= {"red_fraction", "success"} and info["red_fraction"].shape == (1,)
    task = video_env.unwrapped
    assert isinstance(task, fc.FlipClothEnv)
    assert task.single_action_space == gym.spaces.Discrete(36)
    assert task.agent.uid == "nextage" and task.control_mode == "passive"
    assert task.agent.robot.pose.p[0].tolist() == pytest.approx([0.0, 0.0, 0.97], abs=1e-6)
    obs, _ = video_env.reset(seed=3)
    rgb = obs["sensor_data"][Nextage.HEAD_CAMERA_UID]["rgb"]
    assert rgb.dtype == torch.uint8 and tuple(rgb.shape) == (1, 84, 84, 3)
    frame = video_env.render()  # the scene camera, a gap, and the agent's view at the same height
    assert tuple(frame.shape) == (1, 64, 64 + 8 + 64, 3)
    assert torch.equal(frame[0, ::16, 72::16].cpu(), rgb[0, ::21, ::21].cpu())  # nearest: 84 -> 64 px
    spec = task_class(TASK)
    assert spec.paper_iterations == 16 and not spec.deterministic and spec.episode_metrics == ("red_fraction",)


def test_bad_actions_raise(envs):
    agent_env, video_env = envs
    agent_env.reset(seed=0)
    for bad in (36, -1, 1.5, torch.tensor([2.0]), torch.tensor([0, 1]), np.array([[1]]), True, "3"):
        with pytest.raises(ValueError):
            agent_env.step(bad)
    with pytest.raises(ValueError):
        video_env.unwrapped.step(40)


def test_no_render_backend_still_builds():
    """The CPU vector env's probe (obs_mode none, no renderer) works: evaluate() has the keys."""
    env = gym.make(TASK, obs_mode="none", sim_backend="cpu", render_backend="none", compile_cloth=True)
    try:
        info = env.unwrapped.evaluate()
        assert set(info) == {"red_fraction", "success"}
        assert torch.isnan(info["red_fraction"]).all()
        cfg = env.unwrapped.cloth_config
        assert cfg.compile and cfg.table_height == fc.TABLE_TOP_Z and cfg.side == fc.CLOTH_SIDE
    finally:
        env.close()
    env = gym.make(TASK, obs_mode="none", sim_backend="cpu", render_backend="none", compile_cloth=False)
    try:
        assert not env.unwrapped.cloth_config.compile
    finally:
        env.close()


# ---------------------------------------------------------------------------- reach ----
def test_ik_reaches_every_pick_and_place_point(envs, kin):
    """For fresh episodes: every pick's grasp point (the particle it grasps) and the carrying
    point above it are reached tool down by the arm the task picks; every place point is
    reached by both arms from the release height up to the carrying height."""
    _, video_env = envs
    task = video_env.unwrapped
    lift = task.cloth_config.lift
    for seed in range(8):
        video_env.reset(seed=seed)
        for pick in range(6):
            plan = task._plan(torch.tensor([6 * pick]))
            assert plan.reach.item(), (seed, pick)
            side = "left" if plan.use_left.item() else "right"
            g = plan.grasp_pt[0]
            rest_z = fc.TABLE_TOP_Z + task.cloth_config.thickness / 2
            assert g[2].item() == pytest.approx(rest_z, abs=1e-4)
            targets = torch.stack([g, torch.tensor([g[0], g[1], fc.TABLE_TOP_Z + lift])])
            targets = targets - torch.tensor([0.0, 0.0, WAIST_Z])
            _arm_checks(kin, side, kin.ik(targets, side), targets)
            if seed == 0:  # the simulated robot agrees with the kinematics
                robot = task.agent.robot
                qpos = robot.get_qpos().clone()
                qpos[0, Nextage.arm_qpos_index(side)] = kin.ik(targets[:1], side)[0].float()
                robot.set_qpos(qpos)
                tip = task.agent.tool_tip_pose(side).p[0]
                assert (tip - g).norm().item() < 0.005, (side, tip, g)
    place = task.place_points()
    for side in ("left", "right"):
        for h in (task.cloth_config.release_height + task.cloth_config.thickness / 2, 0.06, lift):
            targets = torch.cat([place, torch.full((6, 1), fc.TABLE_TOP_Z + h - WAIST_Z)], 1)
            _arm_checks(kin, side, kin.ik(targets, side), targets)
    video_env.reset(seed=0)


def test_grids_follow_the_cloth(envs):
    _, video_env = envs
    task = video_env.unwrapped
    video_env.reset(seed=1)
    pts = task.pick_points()[0]
    bb = task.cloth.bounding_box_xy()[0].tolist()
    f = fc.PICK_INSET
    # reading order: row 0 far (+x), col 0 the robot's left (+y)
    def at(fx, fy):
        return [bb[0] + fx * (bb[2] - bb[0]), bb[1] + fy * (bb[3] - bb[1])]

    assert pts[0].tolist() == pytest.approx(at(1 - f, 1 - f), abs=1e-5)
    assert pts[5].tolist() == pytest.approx(at(f, f), abs=1e-5)
    assert pts[1, 1].item() == pytest.approx((bb[1] + bb[3]) / 2, abs=1e-5)
    place = task.place_points()
    grid = [[x, y] for x in fc.PLACE_X for y in fc.PLACE_Y]
    np.testing.assert_allclose(place.numpy(), grid, atol=1e-6)
    # the cloth lies inside the table and the camera's view; moving it moves the pick grid
    pos = task.cloth.pos[0]
    assert fc.TABLE_X[0] < pos[:, 0].min() and pos[:, 0].max() < 0.46
    task.cloth.pos = task.cloth.pos + torch.tensor([0.01, 0.02, 0.0])
    np.testing.assert_allclose((task.pick_points()[0] - pts).numpy(), [[0.01, 0.02]] * 6, atol=1e-5)
    video_env.reset(seed=0)


# ---------------------------------------------------------------------------- cloth ----
def test_random_episode_physics_reward_and_truncation(envs):
    """30 random actions: the reward is 5 x the red fraction of the returned image (computed
    here), the cloth stays physical, episodes truncate (never terminate) after 30 actions."""
    agent_env, _ = envs
    task = agent_env.unwrapped
    cloth = task.cloth
    obs, info = agent_env.reset(seed=11)
    assert info["red_fraction"].item() == pytest.approx(independent_red_fraction(obs)[0], abs=1e-9)
    assert info["red_fraction"].item() < 0.005  # green side up
    gen = torch.Generator().manual_seed(0)
    rewards = []
    for t in range(30):
        obs, reward, terminated, truncated, info = agent_env.step(torch.randint(36, (1,), generator=gen))
        red = independent_red_fraction(obs)
        assert reward.shape == (1,) and reward.dtype == torch.float32
        assert reward.item() == pytest.approx(5.0 * red[0], abs=1e-6)
        assert info["red_fraction"].item() == pytest.approx(red[0], abs=1e-7)
        assert info["success"].item() == (red[0] > 0.05)
        assert not terminated.item() and truncated.item() == (t == 29)
        pos = cloth.pos
        assert torch.isfinite(pos).all()
        assert pos[..., 2].min().item() >= fc.TABLE_TOP_Z - 1e-5  # nothing below the table top
        rewards.append(reward.item())
    assert cloth.structural_stretch().item() < 0.10
    xy = cloth.pos[0, :, :2]
    assert fc.TABLE_X[0] < xy[:, 0].min() and xy[:, 0].max() < fc.TABLE_X[1]
    assert xy[:, 1].abs().max() < fc.TABLE_HALF_WIDTH
    assert max(rewards) > 0  # random actions show some red


def test_corner_fold_shows_red_and_the_reverse_hides_it(envs):
    agent_env, _ = envs
    task = agent_env.unwrapped
    obs, info = agent_env.reset(seed=0)
    flat = info["red_fraction"].item()
    obs, reward, _, _, info = agent_env.step(torch.tensor([FOLD]))
    folded = info["red_fraction"].item()
    plan = task.last_plan
    assert plan.reach.item() and task.last_pick_place.grasped.item()
    # the grasped particle (one grid step in from the near-right corner) lands at the place
    landed = task.cloth.pos[0, plan.particle[0], :2]
    assert (landed - task.place_points()[0]).norm().item() < 0.03
    # reverse: grasp the folded flap where it lies (the top-layer particle nearest the far-left
    # place point among the six picks) and take it back to the near-right place point
    rest_z = fc.TABLE_TOP_Z + task.cloth_config.thickness / 2
    picks = []
    for pick in range(6):
        p = task._plan(torch.tensor([6 * pick + UNFOLD_PLACE]))
        if p.grasp_pt[0, 2].item() > rest_z + task.cloth_config.thickness / 2:  # top layer
            picks.append(((p.grasp_pt[0, :2] - task.place_points()[0]).norm().item(), pick))
    assert picks, "no pick point lands on the folded flap"
    pick = min(picks)[1]
    _, _, _, _, info = agent_env.step(torch.tensor([6 * pick + UNFOLD_PLACE]))
    unfolded = info["red_fraction"].item()
    print(f"red fraction flat {flat:.4f} folded {folded:.4f} unfolded {unfolded:.4f} (pick {pick})")
    assert flat < 0.005
    assert folded > 0.05
    assert reward.item() == pytest.approx(5 * folded, abs=1e-6)
    assert unfolded < 0.5 * folded


def test_same_seed_same_images(envs):
    agent_env, _ = envs
    runs = []
    for seed in (5, 5, 6):
        obs, _ = agent_env.reset(seed=seed)
        images = [obs]
        for a in (FOLD, 13):
            obs, *_ = agent_env.step(torch.tensor([a]))
            images.append(obs)
        runs.append(torch.stack(images))
    assert torch.equal(runs[0], runs[1])
    assert not torch.equal(runs[0][0], runs[2][0])  # the seed moves the cloth


@pytest.mark.slow
def test_cpu_vector_env_matches_the_single_env(envs):
    """2 envs on the CPU backend (one in a worker process) = the module's env run on each seed."""
    agent_env, _ = envs
    actions = [torch.tensor([FOLD, 13]), torch.tensor([UNFOLD_PLACE, FOLD])]
    vec = make_env(TASK, num_envs=2, sim_backend="cpu")
    try:
        vec.reset(seed=[5, 6])
        for a in actions:
            obs_v, r_v, _, _, info_v = vec.step(a)
    finally:
        vec.close()
    for i, seed in enumerate((5, 6)):
        agent_env.reset(seed=seed)
        for a in actions:
            obs_s, r_s, _, _, info_s = agent_env.step(a[i:i + 1])
        assert torch.equal(obs_v[i], obs_s[0])
        assert r_v[i].item() == r_s.item() and info_v["red_fraction"][i].item() == info_s["red_fraction"].item()


def test_state_dict_round_trip(envs):
    """get_state_dict() carries the robot, the cloth (particles, velocities, grasp) and the step
    count: restored, even into another episode, an action repeats its observation, reward and
    cloth bit for bit, and the time limit counts on from the saved step."""
    agent_env, _ = envs
    task = agent_env.unwrapped
    agent_env.reset(seed=4)
    agent_env.step(torch.tensor([FOLD]))
    state = task.get_state_dict()
    assert state["cloth"]["pos"].shape == (1, task.cloth.N * 3)
    assert state["elapsed_steps"].tolist() == [[1]]
    obs1, reward1, _, truncated1, info1 = agent_env.step(torch.tensor([13]))
    cloth1 = task.cloth.state_dict()
    agent_env.reset(seed=9)  # another episode: another cloth, step count and robot pose
    agent_env.step(torch.tensor([5]))
    home = torch.as_tensor(Nextage.qpos_from_joints({"HEAD_JOINT1": fc.HEAD_PITCH}, base="home"))
    task.agent.robot.set_qpos(home[None])
    task.set_state_dict(state)
    assert torch.equal(task.agent.robot.get_qpos()[0], task._observe_qpos)
    assert task.elapsed_steps.tolist() == [1]
    obs2, reward2, _, truncated2, info2 = agent_env.step(torch.tensor([13]))
    assert torch.equal(obs1, obs2) and torch.equal(reward1, reward2)
    assert torch.equal(info1["red_fraction"], info2["red_fraction"])
    assert not truncated1.item() and not truncated2.item()
    for key, value in task.cloth.state_dict().items():
        assert torch.equal(value, cloth1[key]), key
    # the step count decides the truncation
    task.set_state_dict(dict(state, elapsed_steps=torch.tensor([[fc.EPISODE_STEPS - 1]])))
    assert agent_env.step(torch.tensor([13]))[3].item()
    # a held particle (mid pick-and-place) is part of the state
    task.set_state_dict(state)
    task.cloth.grasp(None, torch.tensor([17]))
    held = task.get_state_dict()
    task.cloth.release()
    task.set_state_dict(held)
    assert task.cloth.grasped.tolist() == [17]
    assert torch.equal(task.cloth.gripper, task.cloth.pos[:, 17])
    task.set_state_dict(state)
    assert task.cloth.grasped.tolist() == [-1]


# -------------------------------------------------------------------------- planner ----
PLANNER_CANDIDATES = [FOLD, 13, 5, 21]


def _replayed_reward(env, seed: int, actions: list[int]) -> float:
    """The reward of the last of ``actions``, replayed from a fresh reset (no state restore)."""
    env.reset(seed=seed)
    for a in actions:
        reward = env.step(torch.tensor([a]))[1]
    return float(reward)


def test_planner_takes_the_candidate_of_highest_reward(envs):
    """Every planned action is the argmax of its candidates' true rewards, each replayed here
    from a reset; the episode's rewards are those rewards."""
    agent_env, _ = envs
    seed = 3
    rewards, actions = reference.cloth_planner_episode(agent_env, seed, PLANNER_CANDIDATES, steps=2)
    for t in range(2):
        tried = [_replayed_reward(agent_env, seed, actions[:t] + [c]) for c in PLANNER_CANDIDATES]
        assert len(set(tried)) > 1, tried  # the candidates differ: the choice is a real one
        assert actions[t] == PLANNER_CANDIDATES[int(np.argmax(tried))], (t, tried)
        assert rewards[t] == max(tried)


def test_deeper_lookahead_scores_the_best_two_step_sum(envs):
    """Depth 2, width 2: the score is the best two-step reward sum over the two first actions of
    highest reward (brute force by replay), the action its first; the env is left as it was."""
    agent_env, _ = envs
    task = agent_env.unwrapped
    seed, candidates = 2, PLANNER_CANDIDATES[:3]
    agent_env.reset(seed=seed)
    before = task.get_state_dict()
    action, score, first = reference.cloth_lookahead(agent_env, candidates, depth=2, width=2)
    after = task.get_state_dict()
    for key in ("pos", "vel"):
        assert torch.equal(after["cloth"][key], before["cloth"][key])
    assert torch.equal(after["elapsed_steps"], before["elapsed_steps"])
    assert first == [_replayed_reward(agent_env, seed, [c]) for c in candidates]
    top2 = sorted(range(3), key=lambda i: -first[i])[:2]
    sums = {(i, j): first[i] + _replayed_reward(agent_env, seed, [candidates[i], candidates[j]])
            for i in top2 for j in range(3)}
    (i_best, _), best = max(sums.items(), key=lambda kv: kv[1])
    assert score == pytest.approx(best, abs=1e-6) and action == candidates[i_best]


def test_reference_writes_the_planner_row_and_keeps_the_others(tmp_path, monkeypatch):
    """``--policies planner`` on the cloth appends its row (mean and population std of the
    episode returns, each episode a jittered placement) and leaves the other rows as they were.
    The episodes are stubbed: the planner itself is tested above."""
    out = tmp_path / "reference_returns.csv"
    old = [dict(task="PlanarReach6-v1", policy="random", episodes="1000", return_mean="-12.2", return_std="1.4",
                settings="seed=0", plan=""),
           dict(task=TASK, policy="random", episodes="100", return_mean="3.55", return_std="0.62", settings="seed=0",
                plan="")]
    atomic_write_csv(out, old, reference.FIELDS)
    episodes = []

    class Env:
        def close(self):
            episodes.append("closed")

    def episode(env, seed, candidates, depth, width):
        episodes.append((seed, candidates, depth, width))
        return [1.0, 9.0 + 2 * (seed - 5)], [0, 1]

    monkeypatch.setattr(reference, "make_env", lambda task, **kwargs: Env())
    monkeypatch.setattr(reference, "cloth_planner_episode", episode)
    cfg = reference.ReferenceConfig(tasks=[TASK], policies=["planner"], cloth_planner_episodes=2, seed=5,
                                    cloth_lookahead_depth=2, cloth_candidates=[FOLD, 3], out=out)
    reference.compute(cfg)
    assert episodes == [(5, [FOLD, 3], 2, 3), (6, [FOLD, 3], 2, 3), "closed"]
    rows = read_csv(out)
    assert rows[:2] == old and len(rows) == 3
    assert rows[2] == dict(task=TASK, policy="planner", episodes="2", return_mean="11.0", return_std="1.0",
                           settings=f"lookahead_depth=2; lookahead_width=3; candidates={FOLD} 3; "
                                    "reward=head camera; seeds=5-6; returns=10.0000 12.0000", plan="")
    assert planner_plan(TASK, out) is None  # one plan per episode: none to replay

    # the greedy planner: the same search at depth 1, its own row beside the planner's
    episodes.clear()
    reference.compute(dataclasses.replace(cfg, policies=["greedy_planner"]))
    assert episodes == [(5, [FOLD, 3], 1, 3), (6, [FOLD, 3], 1, 3), "closed"]
    rows = read_csv(out)
    assert rows[2]["policy"] == "planner" and rows[3]["policy"] == "greedy_planner"
    assert rows[3]["settings"].startswith(f"lookahead_depth=1; candidates={FOLD} 3;")
    assert not (out.parent / f".{out.stem}_planner").exists()  # finished episodes cleared with their rows


def test_reference_rows_are_replaced_in_place():
    old = [dict(task="A", policy="random", v=1), dict(task="A", policy="planner", v=2), dict(task="B", policy="random", v=3)]
    new = [dict(task="B", policy="planner", v=4), dict(task="A", policy="planner", v=5)]
    assert reference.merged_rows(old, new) == [old[0], new[1], old[2], new[0]]


def test_reference_refuses_bad_cloth_candidates():
    for bad in ([3, 36], [-1], [], [4, 4]):
        with pytest.raises(SystemExit, match="cloth_candidates"):
            reference.check_config(reference.ReferenceConfig(cloth_candidates=bad))


# ---------------------------------------------------------------------------- robot ----
def _hide_arms(task, hidden: bool):
    for link in task.agent.robot.links:
        if link.name.startswith(("LARM", "RARM")):
            for obj in link._objs:
                body = obj.entity.find_component_by_type(sapien.render.RenderBodyComponent)
                if body is not None:
                    body.visibility = 0.0 if hidden else 1.0


def _head_image(task):
    task._sensor_cache = None
    return task.head_camera_rgb().clone()


def test_arms_are_out_of_the_camera_view(envs):
    """Hiding both arms does not change the observation (after reset and after an action);
    with the arms in the home pose (hands over the table) it would."""
    agent_env, _ = envs
    task = agent_env.unwrapped
    obs, _ = agent_env.reset(seed=2)
    for step in range(2):
        shown = _head_image(task)
        assert torch.equal(shown, obs[:, :].permute(0, 2, 3, 1))
        _hide_arms(task, True)
        try:
            assert torch.equal(_head_image(task), shown)
        finally:
            _hide_arms(task, False)
        obs, *_ = agent_env.step(torch.tensor([FOLD]))
    qpos = task.agent.robot.get_qpos().clone()
    home = torch.as_tensor(Nextage.qpos_from_joints({"HEAD_JOINT1": fc.HEAD_PITCH}, base="home"))
    task.agent.robot.set_qpos(home[None])
    try:
        shown = _head_image(task)
        _hide_arms(task, True)
        assert not torch.equal(_head_image(task), shown)
    finally:
        _hide_arms(task, False)
        task.agent.robot.set_qpos(qpos)
        task._sensor_cache = None


def test_video_mode_moves_the_arm_along_the_pick_and_place(envs):
    """With render_mode="rgb_array" each action reports intermediate poses (the hook that
    RecordEpisode(render_substeps=True) records): the acting arm's tool tip goes down to the
    grasp point, the grasped particle follows the tool tip, the tip comes down at the place
    point, and the arm ends in the off pose."""
    _, video_env = envs
    task = video_env.unwrapped
    video_env.reset(seed=0)
    frames = []

    def record():
        held = task.cloth.grasped[0].item()
        frames.append(dict(
            qpos=task.agent.robot.get_qpos()[0].clone(),
            tips={s: task.agent.tool_tip_pose(s).p[0].clone() for s in ("left", "right")},
            held=task.cloth.pos[0, held].clone() if held >= 0 else None,
        ))

    task._after_simulation_step = record
    try:
        video_env.step(FOLD)
    finally:
        del task._after_simulation_step
    plan = task.last_plan
    side = "left" if plan.use_left.item() else "right"
    other = "right" if side == "left" else "left"
    assert len(frames) >= 10
    tips = torch.stack([f["tips"][side] for f in frames])
    grasp, place = plan.grasp_pt[0], task.place_points()[0]
    assert (tips - grasp).norm(dim=1).min().item() < 0.005  # reaches the grasp point
    release_z = fc.TABLE_TOP_Z + task.cloth_config.thickness / 2 + task.cloth_config.release_height
    release = torch.cat([place, torch.tensor([release_z])])
    assert (tips - release).norm(dim=1).min().item() < 0.01  # comes down at the place point
    assert tips[:, 2].max().item() > fc.TABLE_TOP_Z + 0.9 * task.cloth_config.lift  # lifts
    carried = [(f["tips"][side] - f["held"]).norm().item() for f in frames if f["held"] is not None]
    assert len(carried) >= 3 and max(carried) < 0.005  # the grasped particle is at the tool tip
    other_idx = Nextage.arm_qpos_index(other)
    observe = task._observe_qpos
    assert all(torch.allclose(f["qpos"][other_idx], observe[other_idx]) for f in frames)
    assert torch.allclose(task.agent.robot.get_qpos()[0], observe)  # back in the off pose
    # the video path changes nothing in the physics: same cloth as the training path
    agent_env, _ = envs
    agent_env.reset(seed=0)
    agent_env.step(torch.tensor([FOLD]))
    assert torch.equal(agent_env.unwrapped.cloth.pos, task.cloth.pos)


@pytest.mark.gpu
def test_gpu_batch_matches_cpu_shapes_and_reward():
    env = make_env(TASK, num_envs=4, seed=0, sim_backend="gpu")
    try:
        obs, info = env.reset()
        assert obs.shape == (4, 3, 84, 84) and obs.dtype == torch.uint8
        assert (info["red_fraction"] < 0.005).all()
        obs, reward, _, _, info = env.step(torch.tensor([FOLD, FOLD, 0, 35]))
        red = independent_red_fraction(obs.cpu())
        assert torch.allclose(reward.cpu(), torch.as_tensor(5 * red, dtype=torch.float32), atol=1e-6)
        assert (info["red_fraction"][:2] > 0.05).all()
        assert torch.isfinite(env.unwrapped.cloth.pos).all()
    finally:
        env.close()


def test_the_reference_skips_the_policies_a_task_does_not_have(tmp_path, monkeypatch):
    monkeypatch.setattr(reference, "make_env", lambda *args, **kwargs: pytest.fail("built an env"))
    rows = reference.compute(reference.ReferenceConfig(tasks=[TASK], policies=["never_move"], out=tmp_path / "r.csv"))
    assert rows == [] and read_csv(tmp_path / "r.csv") == []


def test_the_solved_state_is_the_cloth_turned_over_on_its_footprint(envs):
    agent_env, _ = envs
    agent_env.reset(seed=2)
    task = agent_env.unwrapped
    footprint = task.cloth.bounding_box_xy().clone()
    assert float(task.evaluate()["red_fraction"][0]) == 0.0  # green side up at the start
    task.show_solved_state()
    assert torch.allclose(task.cloth.bounding_box_xy(), footprint)  # where it lay, red side up
    red = float(task.evaluate()["red_fraction"][0])
    # the ceiling's per-step reward (41.85 / 30 in the reference table: 5 x 28% of the image)
    assert red == pytest.approx(load_reference()[(TASK, "ceiling")] / 30 / task.reward_scale, abs=0.02)
    agent_env.reset(seed=2)


def test_a_stopped_planner_reference_resumes_with_the_episodes_it_finished(tmp_path, monkeypatch):
    ran = []

    def episode(env, seed, candidates, depth, width):
        ran.append(seed)
        if seed == 6 and len(ran) == 2:
            raise KeyboardInterrupt  # stopped during its second episode
        return [float(seed)], [0]

    monkeypatch.setattr(reference, "make_env", lambda task, **kwargs: type("Env", (), {"close": lambda self: None})())
    monkeypatch.setattr(reference, "cloth_planner_episode", episode)
    cfg = reference.ReferenceConfig(tasks=[TASK], policies=["planner"], cloth_planner_episodes=2, seed=5,
                                    cloth_lookahead_depth=2, cloth_candidates=[FOLD, 3], out=tmp_path / "r.csv")
    with pytest.raises(KeyboardInterrupt):
        reference.compute(cfg)
    assert (reference.finished_episodes(TASK, cfg) / "seed_5.json").exists() and not (tmp_path / "r.csv").exists()
    reference.compute(dataclasses.replace(cfg, cloth_lookahead_width=2))  # another search: starts afresh
    assert ran == [5, 6, 5, 6]
    reference.compute(cfg)
    assert ran == [5, 6, 5, 6, 6]  # episode 5 read back, 6 run
    (row,) = [r for r in read_csv(cfg.out) if r["settings"].startswith("lookahead_depth=2; lookahead_width=3")]
    assert row["settings"].endswith("returns=5.0000 6.0000")
    assert not (tmp_path / ".r_planner").exists()  # the rows hold them now
