"""PlanarReach tasks: kinematics, reward, image, determinism, API conformance."""

import socket

import gymnasium as gym
import numpy as np
import pytest
import torch

from ddpp_bench.bench.visibility import unseen_moves
from ddpp_bench.envs import make_env
from ddpp_bench.tasks.planar_reach import INCREMENTS, TARGET_XY, planar_fk


def analytic_tip(q: np.ndarray) -> np.ndarray:
    """Tip of the chain computed link by link with numpy (independent of planar_fk)."""
    n, x, y, angle = len(q), 0.0, 0.0, 0.0
    for qi in q:
        angle += qi
        x += np.cos(angle) / n
        y += np.sin(angle) / n
    return np.array([x, y])


@pytest.fixture(scope="module", params=[6, 15])
def env(request):
    e = make_env(f"PlanarReach{request.param}-v1", seed=0, sim_backend="cpu")
    yield e
    e.close()


def test_spaces_and_start_state(env):
    n = env.num_actions // 5
    assert env.num_actions == 5 * n and env.obs_shape == (1, 84, 84)
    obs, info = env.reset()
    assert obs.dtype == torch.uint8 and obs.shape == (1, 1, 84, 84)
    torch.testing.assert_close(info["ee_pos"], torch.tensor([[1.0, 0.0]]))
    assert torch.all(env.unwrapped.arm.get_qpos() == 0)


def random_walk(env, seed: int):
    """30 uniformly random actions from the reset: per step, the joint angles they give (numpy,
    independent of the task) and what the env returned."""
    rng = np.random.default_rng(seed)
    env.reset()
    q = np.zeros(env.num_actions // 5)
    for t in range(30):
        a = int(rng.integers(env.num_actions))
        q[a // 5] += INCREMENTS[a % 5]
        yield t, q.copy(), env.step(torch.tensor([a]))


def test_forward_kinematics_and_reward_after_random_actions(env):
    for t, q, (_, reward, terminated, truncated, info) in random_walk(env, 0):
        tip = analytic_tip(q)
        np.testing.assert_allclose(info["ee_pos"][0].numpy(), tip, atol=1e-5)
        l1 = abs(TARGET_XY[0] - tip[0]) + abs(TARGET_XY[1] - tip[1])
        assert reward.item() == pytest.approx(-l1, abs=1e-5)
        assert info["l1_dist"].item() == pytest.approx(l1, abs=1e-5)
        assert not terminated.item()
        assert truncated.item() == (t == 29)  # time-limit truncation after 30 steps
    np.testing.assert_allclose(env.unwrapped.arm.get_qpos()[0].numpy(), q, atol=1e-6)
    np.testing.assert_allclose(planar_fk(torch.tensor(q)[None]).numpy()[0], analytic_tip(q), atol=1e-9)


def test_zero_increment_changes_nothing(env):
    env.reset()
    obs, *_ = env.step(torch.tensor([0]))  # bend joint 0 first so the arm is not trivial
    qpos = env.unwrapped.arm.get_qpos().clone()
    for joint in range(env.num_actions // 5):
        obs2, *_ = env.step(torch.tensor([5 * joint + 2]))  # increment index 2 is 0 rad
        assert torch.equal(env.unwrapped.arm.get_qpos(), qpos)
        assert torch.equal(obs2, obs)


def test_never_move_reference_is_the_return_of_holding_still(env):
    from ddpp_bench.evidence.reference import never_move_return

    env.reset()
    total = sum(env.step(torch.tensor([2]))[1].item() for _ in range(30))  # joint 0, increment 0 rad
    assert never_move_return(env.num_actions // 5) == pytest.approx(total, abs=1e-4)
    assert never_move_return(env.num_actions // 5) == pytest.approx(-30 * (1.0 - TARGET_XY[0]), abs=1e-9)


@pytest.mark.parametrize("n_links", [6, 15])
def test_every_nonzero_move_changes_the_image(n_links):
    invisible, changed, tried = unseen_moves(f"PlanarReach{n_links}-v1", count=10)
    assert tried == 11 * 4 * n_links
    assert invisible == [], f"(pose, action) pairs with an unchanged image: {invisible}"
    assert changed == [], f"zero increments that changed the image: {changed}"


@pytest.mark.slow
def test_the_camera_view_of_v0_hides_moves():
    invisible, changed, tried = unseen_moves("PlanarReach15-v0", count=2)
    assert len(invisible) > 0.05 * tried and changed == []


def test_drawn_view_is_grayscale_and_matches_the_camera_framing():
    """v1 draws what v0's SAPIEN top camera shows (same framing and orientation), anti-aliased."""
    views = {}
    for version in ("v0", "v1"):
        e = make_env(f"PlanarReach6-{version}", seed=0, sim_backend="cpu")
        e.reset()
        for a in [4, 4, 4, 9, 9, 24, 24]:  # bend joints 0, 1 and 4 the same way
            obs, *_ = e.step(torch.tensor([a]))
        views[version] = obs[0, 0].numpy().astype(int)
        e.close()
    camera, drawn = views["v0"] > 100, views["v1"] > 100
    assert (camera & drawn).sum() >= 0.7 * drawn.sum()  # the same arm in the same place
    assert len(np.unique(views["v1"])) > 10  # anti-aliased edges, not a binary mask


def arm_mask(obs: torch.Tensor) -> np.ndarray:
    return obs[0, 0].numpy() > 100  # the white arm on a black background


def test_image_shows_the_arm(env):
    n = env.num_actions // 5
    obs, _ = env.reset()
    pixels = arm_mask(obs).sum()
    # 1 m of arm at 40 px/m and 2 px width: about 80-130 px.
    assert 60 <= pixels <= 200, pixels
    # Straight along +x, which is image "up": the arm lies in a narrow vertical band.
    rows, cols = np.nonzero(arm_mask(obs))
    assert cols.max() - cols.min() <= 6 and rows.max() - rows.min() >= 35

    # Moving the last joint changes pixels only near the last link's tip end (top of the image).
    for _ in range(6):
        moved, *_ = env.step(torch.tensor([5 * (n - 1) + 4]))
    diff = np.nonzero(arm_mask(moved) != arm_mask(obs))
    assert len(diff[0]) > 0
    tip_row = rows.min()
    link_px = 40 / n + 3
    assert diff[0].max() <= tip_row + link_px + 2, (diff[0].max(), tip_row)

    # Moving the first joint swings the whole arm.
    env.reset()
    for _ in range(6):
        swung, *_ = env.step(torch.tensor([4]))
    assert (arm_mask(swung) != arm_mask(obs)).sum() > 40


def test_determinism_same_seed_same_images():
    runs = []
    for _ in range(2):
        e = make_env("PlanarReach6-v1", seed=3, sim_backend="cpu")
        rng = np.random.default_rng(7)
        frames = [e.reset()[0]]
        for _ in range(10):
            frames.append(e.step(torch.tensor([int(rng.integers(30))]))[0])
        e.close()
        runs.append(torch.stack(frames))
    assert torch.equal(runs[0], runs[1])


@pytest.mark.parametrize("bad, match", [
    (torch.tensor([30]), "out of range"),
    (torch.tensor([-1]), "out of range"),
    (torch.tensor([1.0]), "dtype"),
    (torch.tensor([[1]]), "shape"),
    (torch.tensor([1, 2]), "shape"),
    ("3", "type"),
])
def test_bad_actions_raise_clear_errors(bad, match):
    e = make_env("PlanarReach6-v1", sim_backend="cpu")
    e.reset()
    with pytest.raises(ValueError, match=match) as err:
        e.step(bad)
    assert "[0, 30)" in str(err.value)
    e.close()


def test_unknown_task_and_backend():
    with pytest.raises(ValueError, match="valid: PlanarReach6-v1"):
        make_env("PlanarReach7-v1")
    with pytest.raises(ValueError, match="sim_backend"):
        make_env("PlanarReach6-v1", sim_backend="tpu")


def test_parametrised_form_and_gym_make():
    import ddpp_bench.tasks  # noqa: F401

    e = gym.make("PlanarReach-v1", n_links=4, obs_mode="rgb", sim_backend="cpu", render_backend="cpu")
    assert e.unwrapped.single_action_space == gym.spaces.Discrete(20)
    obs, info = e.reset(seed=0)
    assert obs["sensor_data"]["top_view"]["rgb"].shape == (1, 84, 84, 3)
    e.close()
    with pytest.raises(ValueError, match="n_links"):
        gym.make("PlanarReach-v1", n_links=0, sim_backend="cpu")
    with pytest.raises(ValueError, match="observation must be one of"):
        gym.make("PlanarReach-v1", observation="lidar", sim_backend="cpu")


def test_gymnasium_env_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from mani_skill.utils.wrappers import CPUGymWrapper

    class WithoutSpec(gym.Wrapper):
        """The checker's last step re-makes the env from its spec, which ManiSkill's
        TimeLimitWrapper cannot be (it records no constructor arguments); no spec skips it."""

        spec = None

    # The registered task as a plain single-env gymnasium env, the way ManiSkill users wrap it.
    e = WithoutSpec(CPUGymWrapper(gym.make("PlanarReach6-v1", obs_mode="rgb", render_backend="cpu")))
    check_env(e, skip_render_check=True)
    e.close()


def test_no_network_needed_at_import_or_make(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    e = make_env("PlanarReach15-v1", sim_backend="cpu")
    e.reset()
    e.step(torch.tensor([0]))
    e.close()


def _single_env_rollout(actions):
    single = make_env("PlanarReach6-v1", seed=0, sim_backend="cpu")
    single.reset()
    for a in actions:
        out = single.step(a)
    single.close()
    return out


@pytest.mark.slow
def test_cpu_vector_env_matches_single_envs():
    """3 envs = 1 in this process + 2 in one worker; step and act_and_step agree with single envs,
    and a partial reset touches only the env it names."""
    actions = [torch.tensor([4, 9, 17]), torch.tensor([13, 0, 22]), torch.tensor([2, 28, 5])]
    vec = make_env("PlanarReach6-v1", num_envs=3, seed=0, sim_backend="cpu", num_workers=1)
    try:
        assert vec.num_workers == 1 and vec.obs_shape == (1, 84, 84) and vec.num_actions == 30
        obs_start, _ = vec.reset()
        for a in actions[:-1]:
            vec.step(a)
        seen = []

        def policy(obs_share, rows):  # the last actions, by share: envs 1-2 (worker), env 0 (local)
            assert len(obs_share) == len(rows)
            seen.append(rows)
            return actions[-1][rows.start:rows.stop]

        acted, (obs_v, r_v, _, _, info_v) = vec.act_and_step(policy, obs_start)
        assert seen == [range(1, 3), range(0, 1)], "the worker's share is acted for (and sent) first"
        assert torch.equal(acted, actions[-1])
        obs_r, info_r = vec.reset(seed=[7, 7, 0], env_idx=torch.tensor([2]))
        assert torch.equal(obs_r[2], obs_start[2]) and torch.equal(obs_r[:2], obs_v[:2])
        assert info_r["l1_dist"].shape == (1,)
        assert not torch.equal(obs_v[2], obs_start[2]), "the partial reset changed the returned step batch"
    finally:
        vec.close()
    for i in range(3):
        obs_s, r_s, _, _, info_s = _single_env_rollout([a[i:i + 1] for a in actions])
        assert torch.equal(obs_v[i], obs_s[0])
        assert r_v[i].item() == pytest.approx(r_s.item(), abs=1e-6)
        torch.testing.assert_close(info_v["ee_pos"][i], info_s["ee_pos"][0])


def test_cpu_vector_env_errors_are_clear():
    with pytest.raises(ValueError, match="num_workers must be an integer in 0..num_envs-1=1"):
        make_env("PlanarReach6-v1", num_envs=2, sim_backend="cpu", num_workers=2)
    vec = make_env("PlanarReach6-v1", num_envs=2, sim_backend="cpu", num_workers=1)
    vec.reset()
    with pytest.raises(ValueError, match="bad action shape"):
        vec.step(torch.tensor([1, 2, 3]))
    vec._procs[0].kill()  # a worker that crashes (e.g. killed for memory) is named, not waited for
    vec._procs[0].join()
    with pytest.raises(RuntimeError, match="CPU worker 1 of PlanarReach6-v1 failed:\n.*died"):
        vec.step(torch.tensor([1, 2]))
    vec.close()


def test_simulated_arm_is_where_the_joint_angles_put_it(env):
    """The SAPIEN arm (videos, v0's camera) agrees with the kinematics the task computes with."""
    task = env.unwrapped
    rng = np.random.default_rng(1)
    env.reset()
    for _ in range(12):
        env.step(torch.tensor([int(rng.integers(env.num_actions))]))
    pose = task.tip_link.pose
    w, x, y, z = pose.q[0].unbind(-1)
    tip = pose.p[0, :2] + task.link_length * torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z)])
    torch.testing.assert_close(tip, planar_fk(task.arm.get_qpos())[0], atol=1e-5, rtol=0)


@pytest.mark.parametrize("task", ["PlanarReach6-v1", "PlanarReach15-v1", "PlanarReach6Printed-v1", "PlanarReach15Printed-v1"])
def test_torch_path_is_the_maniskill_task_bit_for_bit(task):
    maniskill, batch = make_env(task, sim_backend="cpu"), make_env(task, num_envs=3, sim_backend="torch")
    assert batch.obs_shape == maniskill.obs_shape and batch.num_actions == maniskill.num_actions
    g = torch.Generator().manual_seed(0)
    obs_m, info_m = maniskill.reset()
    obs_b, info_b = batch.reset()
    for t in range(65):  # over two episode ends
        assert torch.equal(obs_b[1:2], obs_m) and all(torch.equal(info_b[k][1:2], info_m[k]) for k in info_m)
        actions = torch.randint(maniskill.num_actions, (3,), generator=g)
        obs_m, r_m, term_m, trunc_m, info_m = maniskill.step(actions[1:2])
        obs_b, r_b, term_b, trunc_b, info_b = batch.step(actions)
        assert torch.equal(r_b[1:2], r_m) and torch.equal(trunc_b[1:2], trunc_m) and torch.equal(term_b[1:2], term_m)
        if bool(trunc_m[0]):
            obs_m, info_m = maniskill.reset()
            obs_b, info_b = batch.reset()
    maniskill.close()


def test_torch_path_resets_only_the_given_envs_and_refuses_other_tasks():
    env = make_env("PlanarReach6-v1", num_envs=4, sim_backend="torch", agent_obs="joint_angles")
    env.reset()
    env.step(torch.full((4,), 4))
    obs, _ = env.reset(env_idx=torch.tensor([2, 0]))
    assert torch.all(obs[[0, 2]] == 0) and torch.allclose(obs[[1, 3], 0], torch.tensor(INCREMENTS[4]))
    with pytest.raises(ValueError, match="PlanarReach6-v0: sim_backend='torch' draws the arm .*needs a scene"):
        make_env("PlanarReach6-v0", sim_backend="torch")
    with pytest.raises(ValueError, match="FlipCloth-v0 has no batched torch path"):
        make_env("FlipCloth-v0", sim_backend="torch")
    with pytest.raises(ValueError, match="PlanarReach6-v1: sim_backend='torch' takes no control_mode"):
        make_env("PlanarReach6-v1", sim_backend="torch", control_mode="pd_joint_delta_pos")
    with pytest.raises(ValueError, match="no scene to render"):
        make_env("PlanarReach6-v1", sim_backend="torch", render_mode="rgb_array")


def test_unsupported_modes_are_refused_by_name_and_normalized_dense_is_in_0_1():
    import gymnasium as gym

    with pytest.raises(NotImplementedError, match=r"Unsupported obs mode: depth. Must be one of .*'rgb'"):
        gym.make("PlanarReach6-v1", obs_mode="depth", render_backend="none")
    with pytest.raises(ValueError, match=r"control_mode must be one of \('discrete_joint_increment', "
                                         r"'pd_joint_delta_pos'\)"):
        gym.make("PlanarReach6-v1", control_mode="pd_ee_delta_pos", render_backend="none")
    env = gym.make("PlanarReach6-v1", obs_mode="state", reward_mode="normalized_dense", render_backend="none")
    env.reset(seed=0)
    _, reward, *_ = env.step(2)  # a zero increment: the straight arm, 0.317 m (L1) from the target
    assert float(reward[0]) == pytest.approx(1 - 0.317 / (TARGET_XY[0] + np.sqrt(2)), abs=1e-6)
    env.close()
    batch = make_env("PlanarReach15-v1", num_envs=2, sim_backend="torch", reward_mode="normalized_dense")
    batch.reset()
    rewards = batch.step(torch.tensor([2, 7]))[1]
    assert torch.all((rewards > 0) & (rewards <= 1))


def test_the_continuous_mode_moves_every_joint_by_its_clipped_action_times_the_largest_increment():
    env = gym.make("PlanarReach6-v1", obs_mode="state", control_mode="pd_joint_delta_pos", render_backend="none")
    base = env.unwrapped
    assert base.control_mode == "pd_joint_delta_pos"
    assert base.single_action_space == gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1, 6), np.float32)  # batched, as ManiSkill's
    env.reset(seed=0)
    action = np.array([1.0, -0.5, 0.0, 0.25, 3.0, -7.0], np.float32)  # the last two clip to +-1
    _, _, _, _, info = env.step(action)
    expected = torch.tensor([[1.0, -0.5, 0.0, 0.25, 1.0, -1.0]]) * max(map(abs, INCREMENTS))
    assert torch.allclose(base.arm.get_qpos(), expected, atol=1e-7)
    assert torch.allclose(info["ee_pos"], planar_fk(expected), atol=1e-6)
    env.step(env.action_space.sample())  # a sampled (1, 6) action
    for bad, match in ((np.zeros(5, np.float32), "bad action shape"), (np.array([np.nan] * 6), "non-finite"),
                       (np.zeros(6, np.int64), "bad action dtype"), (3, "bad action of type int")):
        with pytest.raises(ValueError, match=match):
            env.step(bad)
    env.close()


@pytest.mark.slow
def test_stable_baselines3_ppo_learns_the_continuous_mode_through_maniskill_s_sb3_wrapper():
    """ManiSkill's PPO setting (state observations, pd_joint_delta_pos, normalized_dense
    rewards) with Stable-Baselines3's PPO behind ManiSkill's own SB3 vector wrapper: from the
    straight arm (0.317 m L1 from the target) the greedy policy gets close within 15,000 steps."""
    from mani_skill.vector.wrappers.sb3 import ManiSkillSB3VectorEnv
    from stable_baselines3 import PPO

    kw = dict(num_envs=1, obs_mode="state", control_mode="pd_joint_delta_pos", reward_mode="normalized_dense",
              render_backend="none")
    train, evaluation = ManiSkillSB3VectorEnv(gym.make("PlanarReach6-v1", **kw)), gym.make("PlanarReach6-v1", **kw)

    def greedy_final_distance(model) -> float:
        obs, _ = evaluation.reset(seed=0)
        for _ in range(30):
            obs, _, _, _, info = evaluation.step(model.predict(obs.numpy(), deterministic=True)[0])
        return float(info["l1_dist"][0])

    model = PPO("MlpPolicy", train, n_steps=300, batch_size=60, gamma=0.95, learning_rate=1e-3, seed=0, device="cpu")
    before = greedy_final_distance(model)
    model.learn(total_timesteps=15_000)
    assert before > 0.3 and greedy_final_distance(model) < 0.15
    train.close()
    evaluation.close()


def test_the_render_shows_target_and_floor_beside_the_agents_view():
    env = gym.make("PlanarReach6-v1", obs_mode="rgb", render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=0)
        frame = env.render()[0]
        height = frame.shape[0]
        view = obs["sensor_data"]["top_view"]["rgb"][0]
        assert frame.shape == (height, 2 * height + 8, 3)
        # the agent's view, enlarged by nearest neighbours, right of an 8-px white gap
        assert (frame[:, height:height + 8] == 255).all()
        idx = (torch.arange(height) * 84 // height).tolist()
        assert torch.equal(frame[::8, height + 8::8].cpu(), view[idx[::8]][:, idx[::8]].cpu())
        # the scene shows the red target and the floor, which the agent's view never does
        scene = frame[:, :height].cpu().int()
        assert ((scene[..., 0] > 150) & (scene[..., 1] < 60)).any()  # red target
        floor = (scene.sum(-1) > 60) & (scene.max(-1).values < 200)  # neither the black sky nor the white arm
        assert floor.float().mean() > 0.3
        assert torch.equal(view[..., 0], view[..., 1])  # still grayscale: no colour reaches the agent
    finally:
        env.close()


# --- the reward as printed (PlanarReach*Printed-v1) --------------------------------------------
@pytest.mark.parametrize("n_links", [6, 15])
def test_the_printed_reading_adds_the_y_term_and_the_named_tasks_fix_their_reading(n_links):
    printed = make_env(f"PlanarReach{n_links}Printed-v1", seed=0, sim_backend="cpu")
    assert printed.unwrapped.reward_reading == "printed" and printed.num_actions == 5 * n_links
    assert make_env(f"PlanarReach{n_links}Printed-v1", sim_backend="torch").task.reward_reading == "printed"
    assert make_env(f"PlanarReach{n_links}-v1", sim_backend="torch").task.reward_reading == "parenthesised"
    for _, q, (_, reward, _, _, info) in random_walk(printed, 1):
        x, y = analytic_tip(q)
        assert reward.item() == pytest.approx(-abs(TARGET_XY[0] - x) + abs(TARGET_XY[1] - y), abs=1e-5)
        assert info["l1_dist"].item() == pytest.approx(abs(TARGET_XY[0] - x) + abs(y), abs=1e-5)
    printed.close()


def test_the_printed_reward_is_best_at_the_disc_edge_above_the_target_and_success_is_near_it():
    from ddpp_bench.tasks.planar_reach import REWARD_RANGE, paper_reward, reach_metrics

    worst, best = REWARD_RANGE["printed"]
    assert best == pytest.approx(0.7304, abs=1e-4) and worst == pytest.approx(-1.683)
    angles = torch.linspace(-np.pi, np.pi, 20001, dtype=torch.float64)
    edge = torch.stack([torch.cos(angles), torch.sin(angles)], -1)  # the reward's extremes lie on the edge
    rewards = paper_reward(edge, "printed")
    assert best - 1e-4 < float(rewards.max()) <= best and worst <= float(rewards.min()) < worst + 1e-6
    assert float(paper_reward(torch.tensor([[TARGET_XY[0], -best]]), "printed")[0]) == pytest.approx(best)
    # a 2-link arm (links of 1/2 m) with its tip at (X_t, 0.7304 - 0.04), then 0.06 lower
    for drop, success in ((0.04, True), (0.06, False)):
        x, y = TARGET_XY[0], best - drop
        elbow = np.arctan2(y, x) - np.arccos(np.hypot(x, y))  # both links at equal angles to the chord
        qpos = torch.tensor([[elbow, 2 * (np.arctan2(y, x) - elbow)]], dtype=torch.float32)
        info = reach_metrics(qpos, 0.05, "printed")
        torch.testing.assert_close(info["ee_pos"][0], torch.tensor([x, y], dtype=torch.float32), atol=1e-5, rtol=0)
        assert bool(info["success"][0]) == success


def test_an_unknown_reading_is_refused_with_the_valid_ones():
    with pytest.raises(ValueError, match="unknown reward_reading 'literal'; valid: parenthesised, printed"):
        gym.make("PlanarReach-v1", reward_reading="literal", render_backend="none")
    with pytest.raises(ValueError, match="unknown reward_reading 'literal'; valid: parenthesised, printed"):
        make_env("PlanarReach-v1", sim_backend="torch", reward_reading="literal")
    env = gym.make("PlanarReach-v1", n_links=4, reward_reading="printed", obs_mode="state", render_backend="none")
    assert env.unwrapped.reward_reading == "printed"
    env.close()


@pytest.mark.parametrize("reading", ["parenthesised", "printed"])
@pytest.mark.parametrize("n_links", [6, 15])
def test_the_beam_planner_finds_the_brute_force_optimum_of_a_short_horizon(reading, n_links):
    """Every action sequence of 3 steps, enumerated, bounds what the planner can find; a beam
    that keeps every joint state finds it exactly, and the task's own beam width does too."""
    import itertools

    from ddpp_bench.evidence.reference import beam_search_reach, greedy_reach, never_move_return
    from ddpp_bench.tasks.planar_reach import sequence_rewards

    steps, num_actions = 3, 5 * n_links
    plans = torch.tensor(list(itertools.product(range(num_actions), repeat=steps)))
    optimum = float(sequence_rewards(plans, n_links, reading).sum(-1).max())
    for width in (num_actions**steps, 5000):
        found, plan = beam_search_reach(n_links, width, steps=steps, reading=reading)
        assert found == pytest.approx(optimum, abs=1e-12)
        assert float(sequence_rewards(torch.tensor([plan]), n_links, reading).sum()) == pytest.approx(found, abs=1e-12)
    greedy, _ = greedy_reach(n_links, reading, steps=steps)
    assert never_move_return(n_links, reading, steps=steps) <= optimum and greedy <= optimum + 1e-12
    if reading == "parenthesised":  # no single action raises the distance reward from the straight start
        assert greedy == pytest.approx(never_move_return(n_links, reading, steps=steps), abs=1e-12)
    else:  # every move pays at once: the greedy planner beats standing still
        assert greedy > never_move_return(n_links, reading, steps=steps) + 0.1


def test_the_results_layer_knows_the_tasks_facts_it_reads_without_the_simulator():
    from typing import get_args

    from ddpp_bench.choices import PRINTED_REWARD_TASKS, STEP_REWARD_BOUNDS, TASK_SCHEDULE_DEFAULTS, TaskId
    from ddpp_bench.config import Schedule
    from ddpp_bench.tasks import task_class

    printed = [t for t in get_args(TaskId) if getattr(task_class(t), "default_reward_reading", None) == "printed"]
    assert printed == list(PRINTED_REWARD_TASKS)
    assert TASK_SCHEDULE_DEFAULTS == {task: Schedule.task_defaults(task) for task in get_args(TaskId)}
    for task in get_args(TaskId):  # bounds just outside the task's own range
        (worst, best), (low, high) = task_class(task).step_reward_range(), STEP_REWARD_BOUNDS[task]
        assert worst - 0.02 < low <= worst and best <= high < best + 0.02, task
