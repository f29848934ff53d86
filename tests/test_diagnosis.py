"""The diagnosis tools: what agents report of the start state, exploration holds, planner
demonstrations, the DQN family's replay ratio, the joint-angle observation and the probe of
untrained exploration."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

from ddpp_bench.agents import DDPPConfig, DQNConfig, MDQNConfig, make_agent
from ddpp_bench.agents.policies import ActionHolds, entropy, epsilon_greedy_probs
from ddpp_bench.envs import make_env
from ddpp_bench.config import DemoConfig, RunConfig
from ddpp_bench.evidence.diagnosis import DiagnosisConfig, summarize
from ddpp_bench.io import REPO_ROOT, atomic_write_csv, atomic_write_json
from ddpp_bench.tasks.planar_reach import plan_return_to_go
from ddpp_bench.reference_table import REFERENCE_RETURNS, load_reference, planner_plan
from ddpp_bench.training import train
from ddpp_bench.tasks.planar_reach import TARGET_XY, planar_fk

ARCHIVE = REPO_ROOT / "results"  # the committed runs

torch.set_num_threads(1)

TINY = dict(task="PlanarReach6-v1", episodes_per_iteration=2, steps_per_episode=10, sim_backend="cpu", device="cpu",
            reference=REFERENCE_RETURNS, dqn=DQNConfig(learning_starts=8, batch_size=8),
            ddpp=DDPPConfig(batch_size=8, min_steps=2, max_steps=4))


def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --- what agents believe of a state ---------------------------------------------------------
def test_epsilon_greedy_probs_and_entropy():
    q = torch.tensor([[0.0, 2.0, 1.0]])
    torch.testing.assert_close(epsilon_greedy_probs(q, 0.3), torch.tensor([[0.1, 0.8, 0.1]]))
    assert entropy(epsilon_greedy_probs(q, 1.0)).item() == pytest.approx(math.log(3))
    assert entropy(epsilon_greedy_probs(q, 0.0)).item() == pytest.approx(0.0, abs=1e-6)


def test_diagnose_reports_each_family_value_and_behaviour_entropy():
    obs = torch.randint(0, 256, (2, 1, 84, 84), dtype=torch.uint8)
    ddpp = make_agent("ddpp", (1, 84, 84), 4, DDPPConfig(eta=2.0))
    prefs = ddpp.net(obs).detach()
    report = ddpp.diagnose(obs)
    assert report["value"] == pytest.approx((torch.logsumexp(2.0 * prefs, 1) / 2.0).mean().item(), rel=1e-5)
    probs = torch.softmax(2.0 * prefs, 1)
    assert report["policy_entropy"] == pytest.approx(-(probs * probs.log()).sum(1).mean().item(), rel=1e-5)

    dqn = make_agent("dqn", (1, 84, 84), 4, DQNConfig(epsilon_start=1.0))
    report = dqn.diagnose(obs)
    assert report["value"] == pytest.approx(dqn.net(obs).max(1).values.mean().item(), rel=1e-5)
    assert report["policy_entropy"] == pytest.approx(math.log(4))  # ε = 1 before any step

    mdqn = make_agent("mdqn", (1, 84, 84), 4, MDQNConfig(exploration="softmax", tau=0.5))
    probs = torch.softmax(mdqn.net(obs).detach() / 0.5, 1)
    assert mdqn.diagnose(obs)["policy_entropy"] == pytest.approx(-(probs * probs.log()).sum(1).mean().item(), rel=1e-5)


# --- exploration holds ----------------------------------------------------------------------
def test_zeta_hold_lengths_follow_the_distribution():
    holds = ActionHolds(mu=2.0, max_steps=5)
    weights = torch.tensor([1, 1 / 4, 1 / 9, 1 / 16, 1 / 25], dtype=torch.float64)
    torch.testing.assert_close(holds.length_probs, weights / weights.sum())
    gen = torch.Generator().manual_seed(0)
    lengths = []
    for _ in range(3000):  # one env: explore once, then count the repeats
        holds.reset()
        length = 1
        holds.apply(torch.tensor([1]), torch.tensor([0]), [0], gen)
        while holds.apply(torch.tensor([2]), torch.tensor([2]), [0], gen).item() == 1:
            length += 1
        lengths.append(length)
    counts = torch.bincount(torch.tensor(lengths), minlength=6)[1:].double() / len(lengths)
    torch.testing.assert_close(counts, holds.length_probs, atol=0.03, rtol=0)


def test_holds_repeat_exploratory_actions_only_per_env_until_reset():
    gen = torch.Generator().manual_seed(0)
    holds = ActionHolds(mu=2.0, max_steps=3)
    holds.length_probs = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)  # every hold lasts 3 steps
    out = holds.apply(torch.tensor([3, 5]), torch.tensor([3, 0]), [10, 11], gen)  # env 11 explores
    assert out.tolist() == [3, 5] and holds.held == {11: (5, 2)}
    for _ in range(2):  # env 11 keeps its exploratory action for 2 more steps, env 10 acts freely
        assert holds.apply(torch.tensor([4, 7]), torch.tensor([4, 7]), [10, 11], gen).tolist() == [4, 5]
    assert holds.apply(torch.tensor([4, 7]), torch.tensor([4, 7]), [10, 11], gen).tolist() == [4, 7]
    holds.apply(torch.tensor([1]), torch.tensor([0]), [11], gen)
    assert holds.held
    holds.reset()
    assert holds.apply(torch.tensor([4, 7]), torch.tensor([4, 7]), [0, 1], gen).tolist() == [4, 7]


def test_agent_with_holds_resumes_its_holds_and_ends_them_with_the_episode():
    agent = make_agent("dqn", (1, 84, 84), 6, DQNConfig(exploration_hold="zeta", hold_mu=1.01, epsilon_start=1.0), seed=1)
    obs = torch.zeros(3, 1, 84, 84, dtype=torch.uint8)
    for _ in range(5):
        agent.act(obs, explore=True)
    assert agent.holds.held  # ε = 1: every env is exploring, most are holding
    clone = make_agent("dqn", (1, 84, 84), 6, agent.config, seed=1)
    clone.load_state_dict(agent.state_dict())
    assert clone.holds.held == agent.holds.held
    assert torch.equal(clone.act(obs, explore=True), agent.act(obs, explore=True))
    agent.on_episode_end(3)
    assert not agent.holds.held


def test_holds_off_by_default_leave_the_agent_as_it_was():
    plain = make_agent("ddpp", (1, 84, 84), 6, DDPPConfig(), seed=3)
    assert plain.holds is None
    obs = torch.randint(0, 256, (2, 1, 84, 84), dtype=torch.uint8)
    assert torch.equal(plain.act(obs, explore=True), make_agent("ddpp", (1, 84, 84), 6, DDPPConfig(), seed=3).act(obs, explore=True))


# --- replay ratio ---------------------------------------------------------------------------
@pytest.mark.parametrize("ratio", [1.0, 1.5, 0.5])
def test_replay_ratio_sets_gradient_steps_per_transition(ratio):
    agent = make_agent("dqn", (1, 84, 84), 3, DQNConfig(learning_starts=4, batch_size=2, replay_ratio=ratio))
    obs = torch.zeros(1, 1, 84, 84, dtype=torch.uint8)
    for t in range(1, 11):
        agent.observe(obs, torch.tensor([0]), torch.tensor([0.0]), obs, torch.tensor([False]), torch.tensor([False]))
        agent.on_step_end()
        assert agent.gradient_steps == max(0, math.floor(ratio * (t - 4 + 1)))


# --- demonstrations and the metrics columns -------------------------------------------------
def test_planner_return_to_go_holds_the_last_pose():
    plan = planner_plan("PlanarReach6-v1", REFERENCE_RETURNS)
    assert plan is not None and len(plan) == 30
    gamma = 0.9
    q = torch.zeros(1, 6, dtype=torch.float64)
    rewards = []
    for a in plan:
        q[0, a // 5] += [-0.0875, -0.0175, 0.0, 0.0175, 0.0875][a % 5]
        rewards.append(-(planar_fk(q)[0] - torch.tensor(TARGET_XY, dtype=torch.float64)).abs().sum().item())
    expected = sum(gamma**t * r for t, r in enumerate(rewards)) + gamma**30 * rewards[-1] / (1 - gamma)
    assert plan_return_to_go(plan, 6, gamma, "parenthesised") == pytest.approx(expected, rel=1e-9)
    assert sum(rewards) == pytest.approx(-5.9668, abs=1e-3)  # the reference table's planner return


@pytest.mark.parametrize("algo", ["dqn", "ddpp"])
def test_demonstrations_fill_the_memory_but_move_no_schedule(tmp_path, algo):
    kinds = {}
    for name, demos in (("own", DemoConfig()), ("demos", DemoConfig(episodes_per_iteration=2, iterations=1))):
        cfg = RunConfig(**TINY, algo=algo, iterations=2, out_root=tmp_path / name, protocol="custom", demos=demos)
        rows = train(cfg, progress=False)
        state = torch.load(cfg.run_dir / "checkpoint.pt", weights_only=False)
        kinds[name] = rows, state["agent"]["counters"], state["agent"]["memory"]
    (own_rows, own, _), (demo_rows, demo, memory) = kinds["own"], kinds["demos"]
    assert demo["demo_transitions"] == 2 * 10 and own["demo_transitions"] == 0
    assert demo["env_steps"] == own["env_steps"] == 2 * 2 * 10
    assert [r["samples"] for r in demo_rows] == [r["samples"] for r in own_rows]
    if algo == "dqn":  # the global memory keeps them; gradient steps follow the own samples only
        assert memory["size"] == 40 + 20 and demo["gradient_steps"] == own["gradient_steps"]
        plan = planner_plan("PlanarReach6-v1", REFERENCE_RETURNS)[:10]
        assert memory["actions"][:20].tolist() == plan + plan  # stored first, at iteration 1's start
    else:  # the local memory drops them with their iteration (E = 3 here keeps both)
        assert memory["size"] == 2 * 20 + 20


def test_metrics_report_beliefs_exploration_and_subproblems(tmp_path):
    rows = train(RunConfig(**TINY, algo="ddpp", iterations=2, out_root=tmp_path), progress=False)
    saved = read_rows(tmp_path / "PlanarReach6-v1" / "ddpp" / "seed_0" / "metrics.csv")
    gamma = DDPPConfig().gamma
    for row, mem in zip(saved, rows):
        assert 0 <= int(row["subproblems_converged"]) <= 2  # 2 episodes · N = 1 sub-problems per iteration
        assert float(row["subproblem_end_loss"]) >= 0
        assert 0.0 < float(row["start_policy_entropy"]) <= math.log(30) + 1e-6
        assert math.isfinite(float(row["start_value"]))
        assert float(row["planner_start_value"]) == pytest.approx(
            plan_return_to_go(planner_plan("PlanarReach6-v1", REFERENCE_RETURNS), 6, gamma, "parenthesised"), abs=1e-5)
        assert 0.0 < float(row["train_min_l1_dist"]) <= 0.317 + 0.05  # 10 steps: close to the start
    dqn = train(RunConfig(**TINY, algo="dqn", iterations=1, out_root=tmp_path), progress=False)
    assert dqn[0]["subproblems_converged"] == "" and dqn[0]["subproblem_end_loss"] == ""


def test_cloth_metrics_have_no_planner_value():
    from ddpp_bench.training import planner_start_value

    assert planner_start_value(RunConfig(task="FlipCloth-v0", algo="dqn", reference=REFERENCE_RETURNS)) is None
    value = planner_start_value(RunConfig(task="PlanarReach6Printed-v1", algo="dqn", reference=REFERENCE_RETURNS))
    assert value == pytest.approx(plan_return_to_go(planner_plan("PlanarReach6Printed-v1", REFERENCE_RETURNS), 6,
                                                    RunConfig(algo="dqn").agent_config().gamma, "printed"))


def test_demonstrations_need_a_plan(tmp_path):
    empty = tmp_path / "reference.csv"
    empty.write_text("task,policy,episodes,return_mean,return_std,settings\n")
    cfg = RunConfig(**(TINY | dict(reference=empty)), algo="dqn", iterations=1, out_root=tmp_path,
                    protocol="planner_demos")
    with pytest.raises(SystemExit, match="needs a planner plan for PlanarReach6-v1"):
        train(cfg, progress=False)
    with pytest.raises(ValueError, match="demos"):
        DemoConfig(episodes_per_iteration=-1)


# --- the joint-angle observation ------------------------------------------------------------
def test_joint_angle_observation_matches_the_arm():
    env = make_env("PlanarReach6-v1", sim_backend="cpu", agent_obs="joint_angles")
    obs, _ = env.reset()
    assert env.obs_shape == (6,) and obs.dtype == torch.float32 and torch.equal(obs, torch.zeros(1, 6))
    obs, *_ = env.step(torch.tensor([4 + 5 * 2]))  # joint 2 by +0.0875
    torch.testing.assert_close(obs, torch.tensor([[0, 0, 0.0875, 0, 0, 0]]))
    env.close()
    with pytest.raises(ValueError, match="FlipCloth-v0's are not"):
        make_env("FlipCloth-v0", sim_backend="cpu", agent_obs="joint_angles")
    with pytest.raises(ValueError, match="unknown agent_obs .depth.; valid: pixels, joint_angles"):
        make_env("PlanarReach6-v1", sim_backend="cpu", agent_obs="depth")


def test_joint_angle_agents_train_on_an_mlp_body(tmp_path):
    for algo in ("duel_ddpp", "dqn"):
        rows = train(RunConfig(**TINY, algo=algo, iterations=1, protocol="custom", agent_obs="joint_angles",
                               out_root=tmp_path), progress=False)
        assert rows[0]["gradient_steps"] > 0
    agent = make_agent("dqn", (6,), 30)
    assert type(agent.net[0]).__name__ == "MLPTorso" and agent.memory.obs.dtype == torch.float32
    with pytest.raises(ValueError, match="images .* or vectors"):
        make_agent("dqn", (6, 2), 30)


# --- named protocols ------------------------------------------------------------------------
def test_protocols_set_the_conditions_and_refuse_contradictions(tmp_path):
    import tyro

    from ddpp_bench.config import PROTOCOLS
    from ddpp_bench.run_record import load_run_config

    cfg = tyro.cli(RunConfig, args=["--protocol", "planner_demos", "--out-root", str(tmp_path)])
    assert cfg.demos == PROTOCOLS["planner_demos"].demos and cfg.demos.episodes_per_iteration > 0
    assert RunConfig().demos == DemoConfig() and RunConfig().protocol == "paper"
    with pytest.raises(ValueError, match="pass --protocol custom"):
        RunConfig(demos=DemoConfig(episodes_per_iteration=3))
    custom = RunConfig(protocol="custom", demos=DemoConfig(episodes_per_iteration=3), agent_obs="joint_angles")
    assert custom.demos.episodes_per_iteration == 3
    with pytest.raises(SystemExit):
        tyro.cli(RunConfig, args=["--protocol", "nope"])
    # a run folder records its protocol; one from before protocols were named gets it inferred
    train(RunConfig(**TINY, algo="dqn", iterations=1, out_root=tmp_path, protocol="planner_demos"), progress=False)
    run_dir = tmp_path / "PlanarReach6-v1" / "dqn" / "seed_0"
    assert load_run_config(run_dir).protocol == "planner_demos"
    record = json.loads((run_dir / "config.json").read_text())
    del record["protocol"]
    (run_dir / "config.json").write_text(json.dumps(record))
    assert load_run_config(run_dir).protocol == "custom"


def test_demonstrations_counted_in_the_budget_take_the_place_of_own_episodes(tmp_path):
    from ddpp_bench.evidence.results import rests_on

    cfg = RunConfig(protocol="planner_demos_in_budget", out_root=tmp_path)
    # 4 own episodes and 1 demonstrated per iteration: the paper's 150 transitions per iteration
    assert (cfg.episodes_per_iteration, cfg.demos.episodes_per_iteration) == (4, 1)
    assert RunConfig(protocol="planner_demos_in_budget", episodes_per_iteration=4).episodes_per_iteration == 4
    with pytest.raises(ValueError, match="sets episodes_per_iteration=4; pass --protocol custom"):
        RunConfig(protocol="planner_demos_in_budget", episodes_per_iteration=3)
    assert rests_on("final/planner_demos", "PlanarReach15-v1", ARCHIVE) == (
        "420 transitions of the planner (whose return is 1.0) beside the samples")
    assert rests_on("final/planner_demos", "PlanarReach6-v1", ARCHIVE).startswith("tuned on this instance; 420 transitions")
    assert rests_on("final/planner_demos_in_budget", "PlanarReach6-v1", ARCHIVE) == (
        "tuned on this instance; 420 of the 2,100 transitions the planner's (whose return is 1.0)")
    assert rests_on("final/paper", "PlanarReach15-v1", ARCHIVE) == "–"


def test_a_verdict_names_fewer_evaluation_episodes_than_its_tasks_default(tmp_path):
    from ddpp_bench.evidence.results import rests_on

    assert rests_on("final/paper", "FlipCloth-v0", ARCHIVE) == "–"  # its runs record the default, 10
    for seed, episodes in enumerate([3, 5, 10]):
        run = tmp_path / "final/cloth_transfer/FlipCloth-v0/dqn" / f"seed_{seed}"
        atomic_write_json(run / "config.json", {"task": "FlipCloth-v0", "algo": "dqn", "iterations": 16,
                                                "eval_episodes": episodes})
    assert rests_on("final/cloth_transfer", "FlipCloth-v0", tmp_path) == (
        "3–5 greedy episodes per evaluation point (the task's default: 10)")


def test_a_demonstration_episode_leaves_the_envs_n_step_windows_alone():
    from ddpp_bench.agents.memory import ReplayMemory

    memory = ReplayMemory(100, (1, 2, 2), gamma=0.5, n_step=2)
    obs = torch.zeros(1, 1, 2, 2, dtype=torch.uint8)
    no = torch.tensor([False])
    memory.add(obs, torch.tensor([7]), torch.tensor([1.0]), obs, no, no)  # an env's episode in progress
    steps = torch.arange(3, dtype=torch.uint8).reshape(3, 1, 1, 1).expand(3, 1, 2, 2)
    memory.add_episode(steps, torch.tensor([0, 1, 2]), torch.tensor([1.0, 2.0, 4.0]), steps + 1,
                       torch.zeros(3, dtype=torch.bool), torch.tensor([False, False, True]))
    assert len(memory) == 3 and len(memory.windows) == 1 and len(memory.windows[0]) == 1
    torch.testing.assert_close(memory.rewards[:3], torch.tensor([1 + 0.5 * 2, 2 + 0.5 * 4, 4.0]))
    torch.testing.assert_close(memory.discount[:3], torch.tensor([0.25, 0.25, 0.5]))
    with pytest.raises(ValueError, match="whole episode"):
        memory.add_episode(steps, torch.tensor([0, 1, 2]), torch.zeros(3), steps, torch.zeros(3, dtype=torch.bool),
                           torch.zeros(3, dtype=torch.bool))


# --- the summary of results/DIAGNOSIS.md -------------------------------------------------------
def _diagnosis_run(root: Path, seed: int, greedy: list[float], iterations: int | None = None, algo: str = "dqn",
                   end_loss: list[float] | None = None):
    folder = root / "expt" / "PlanarReach6-v1" / algo / f"seed_{seed}"
    rows = [dict(iteration=i + 1, samples=150 * (i + 1), greedy_return=g, train_return_mean=-10.0, train_return_std=0.5, start_value=-3.0,
                 planner_start_value=-3.9, start_policy_entropy=0.6, gradient_steps=10 * (i + 1),
                 subproblem_end_loss="" if end_loss is None else end_loss[i], wall_seconds=1.0,
                 train_min_l1_dist=0.3 - 0.01 * i) for i, g in enumerate(greedy)]
    atomic_write_csv(folder / "metrics.csv", rows, list(rows[0]))
    atomic_write_json(folder / "config.json", dict(task="PlanarReach6-v1", algo=algo, iterations=iterations or len(greedy),
                                                   commit="abc1234"))


def test_summary_counts_seeds_beating_never_move_at_the_end_and_over_the_last_five(tmp_path):
    never_move = load_reference()[("PlanarReach6-v1", "never_move")]
    above, below = never_move + 1.0, never_move - 1.0
    _diagnosis_run(tmp_path, 0, [below] * 5 + [above])  # last iteration above, its last five mostly below
    _diagnosis_run(tmp_path, 1, [below] + [above] * 5)
    _diagnosis_run(tmp_path, 2, [above] * 3, iterations=14)  # still running: left out
    (row,) = summarize(DiagnosisConfig(runs=tmp_path))
    assert (row["seeds"], row["seeds_running"], row["samples"]) == (2, 1, 900)
    assert row["greedy_final_mean"] == pytest.approx(above) and row["seeds_beating_never_move"] == 2
    assert row["greedy_last5_mean"] == pytest.approx(((4 * below + above) / 5 + above) / 2, abs=1e-4)
    assert row["seeds_last5_beating_never_move"] == 1
    assert row["closest_l1_dist_mean"] == pytest.approx(0.25) and row["commits"] == "abc1234"
    assert read_rows(tmp_path / "summary.csv")[0]["seeds_last5_beating_never_move"] == "1"


def test_holding_still_in_float32_does_not_beat_never_move(tmp_path):
    """A run that never moves sums 30 float32 rewards of -0.317: -9.509996, not the table's -9.51;
    it is not counted as beating it, while a real gain of 0.01 is."""
    import torch

    held = float(torch.full((30,), -0.317, dtype=torch.float32).sum())
    assert held != -9.51 and abs(held + 9.51) < 1e-4
    _diagnosis_run(tmp_path, 0, [held] * 3)
    _diagnosis_run(tmp_path, 1, [held + 0.01] * 3)
    (row,) = summarize(DiagnosisConfig(runs=tmp_path))
    assert row["seeds_beating_never_move"] == row["seeds_last5_beating_never_move"] == 1


def test_summary_gives_the_ddpp_family_s_last_sub_problem_loss_over_seeds(tmp_path):
    """Median and largest of each seed's last-iteration loss; a diverging seed shows in the
    largest without moving the median; a DQN row (no sub-problems) leaves both blank."""
    for seed, last in enumerate([0.5, 2.0, 900.0]):
        _diagnosis_run(tmp_path, seed, [-9.0, -9.0], algo="ddpp", end_loss=[1.0, last])
    _diagnosis_run(tmp_path, 0, [-9.0, -9.0])
    ddpp, dqn = sorted(summarize(DiagnosisConfig(runs=tmp_path)), key=lambda r: r["algo"])
    assert (ddpp["subproblem_end_loss_final_median"], ddpp["subproblem_end_loss_final_max"]) == (2.0, 900.0)
    written = {r["algo"]: r for r in read_rows(tmp_path / "summary.csv")}
    assert written["dqn"]["subproblem_end_loss_final_median"] == "" and written["ddpp"]["subproblem_end_loss_final_max"] == "900.0"


def test_exploration_probe_takes_each_episodes_closest_approach(monkeypatch):
    from ddpp_bench.evidence import exploration_probe

    # the last joint by +0.0875 rad for 25 steps (the tip swings towards the target), then back
    steps = []

    def chooser(policy, obs_shape, num_actions, episodes, seed, agent_config):
        def choose(obs):
            steps.append(len(steps))
            return torch.full((episodes,), 5 * 5 + (4 if len(steps) <= 25 else 0))
        return choose

    monkeypatch.setattr(exploration_probe, "policy_chooser", chooser)
    closest, start = exploration_probe.closest_approaches("PlanarReach6-v1", "swing", 3, seed=0)
    qpos = torch.zeros(31, 6)
    qpos[:, 5] = torch.cat([torch.arange(26), 25 - torch.arange(1, 6)]) * 0.0875
    l1 = (planar_fk(qpos) - torch.tensor(TARGET_XY)).abs().sum(1)
    assert len(steps) == 30 and int(l1.argmin()) == 25
    assert start == pytest.approx(float(l1[0]), abs=1e-6)
    torch.testing.assert_close(closest, l1.min().expand(3), atol=1e-5, rtol=0)
    assert closest[0] < min(start, float(l1[-1])) - 0.05  # neither the start's distance nor the last step's


def test_exploration_probe_rows_are_seeded_and_replace_only_what_was_computed(tmp_path, monkeypatch):
    from ddpp_bench.evidence import exploration_probe
    from ddpp_bench.evidence.exploration_probe import FIELDS, ProbeConfig, probe

    out = tmp_path / "probe.csv"
    other = {f: "" for f in FIELDS} | dict(task="PlanarReach15-v1", policy="uniform")
    atomic_write_csv(out, [other, {f: "" for f in FIELDS} | dict(task="PlanarReach6-v1", policy="dqn", settings="defaults",
                                                            episodes=8, agent_seeds="0-1")], FIELDS)
    cfg = ProbeConfig(tasks=["PlanarReach6-v1"], algos=["dqn", "bootstrapped_dqn"], episodes=4, seeds="0-1", out=out)
    rows = probe(cfg)
    assert [r["policy"] for r in rows] == ["uniform", "one_action", "dqn", "bootstrapped_dqn"]
    assert all(r["episodes"] == 8 and r["closest_min"] <= min(r["closest_p10"], r["closest_mean"])
               and max(r["closest_p10"], r["closest_mean"]) <= r["start_l1_dist"] for r in rows)
    with open(out) as f:
        written = list(csv.DictReader(f))
    assert [(r["task"], r["policy"]) for r in written] == [("PlanarReach15-v1", "uniform")] + [
        ("PlanarReach6-v1", r["policy"]) for r in rows]
    assert probe(cfg) == rows  # the same seeds, the same episodes
    assert [r["settings"] for r in rows] == ["", "", "defaults", "defaults"]
    built = []
    monkeypatch.setattr(exploration_probe, "make_agent", lambda *a, **kw: built.append(a[3]) or make_agent(*a, **kw))
    cfg.boot_dqn.prior_scale = 3.0
    (*_, changed) = probe(dataclasses.replace(cfg, algos=["bootstrapped_dqn"]))
    assert changed["settings"] == "prior_scale=3.0" and [c.prior_scale for c in built] == [3.0, 3.0]
    with open(out) as f:
        assert sum(r["policy"] == "bootstrapped_dqn" for r in csv.DictReader(f)) == 2  # each settings its row
    probe(dataclasses.replace(cfg, episodes=2, algos=[]))
    with open(out) as f:  # another sample size is another measurement: a row beside
        assert sum(r["policy"] == "uniform" and r["task"] == "PlanarReach6-v1" for r in csv.DictReader(f)) == 2
    with pytest.raises(ValueError, match="ProbeConfig.episodes=0: must be >= 1"):
        ProbeConfig(episodes=0, out=out)
    assert {r["commit"] for r in rows} == {exploration_probe.git_commit()} and rows[0]["device"]
    for task in ("PlanarReach6-v0", "FlipCloth-v0"):  # SAPIEN's camera; the cloth: no torch path
        with pytest.raises(SystemExit, match=f"--tasks {task}: the probe runs a reaching task's batched torch path"):
            probe(ProbeConfig(tasks=[task], out=out))
    monkeypatch.setattr(exploration_probe, "closest_approaches", lambda *a: pytest.fail("probed"))
    monkeypatch.setattr("ddpp_bench.run_record.code_state", lambda: {"dirty": True})
    with pytest.raises(SystemExit, match="published archive"):  # uncommitted code writes no published rows
        probe(ProbeConfig(out=REPO_ROOT / "results/diagnosis/exploration_probe.csv"))


def test_the_planner_plan_is_its_own_column_and_an_older_table_is_refused_by_name(tmp_path):
    from ddpp_bench.reference_table import FIELDS

    assert FIELDS[-1] == "plan" and len(planner_plan("PlanarReach6Printed-v1", REFERENCE_RETURNS)) == 30
    old = tmp_path / "reference.csv"
    old.write_text("task,policy,episodes,return_mean,return_std,settings\n"
                   "PlanarReach6-v1,planner,1,-5.9,0.0,beam_width=5000; plan=24 24 0\n")
    with pytest.raises(SystemExit, match=r"reference.csv has no plan column .*ddpp-bench reference --tasks PlanarReach6-v1"):
        planner_plan("PlanarReach6-v1", old)
