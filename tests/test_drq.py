"""DrQ(ε) and its pieces: the augmentation, n-step returns in the memory, the agent's update
and schedule, mid-episode resume, and its registration in the runner and the sweep."""

from __future__ import annotations

import dataclasses
import io
import json

import pytest
import torch
import torch.nn.functional as F
import tyro

import ddpp_bench.agents.base as base
from ddpp_bench.agents import AugDDPPConfig, DDPPConfig, DQNConfig, DrQConfig, make_agent
from ddpp_bench.agents.augment import augment, random_intensity, random_shift
from ddpp_bench.agents.dqn import dqn_target
from ddpp_bench.agents.memory import ReplayMemory
from ddpp_bench.config import RunConfig
from ddpp_bench.run_folder import RunFolder
from ddpp_bench.run_record import load_run_config
from ddpp_bench.sweep import SweepConfig
from test_agents_training import ChainEnv

torch.set_num_threads(1)


def images(b=16, c=2, h=12, w=10, seed=0) -> torch.Tensor:
    """Random uint8 images, not square, so that rows and columns cannot be mixed up."""
    return torch.randint(0, 256, (b, c, h, w), dtype=torch.uint8, generator=torch.Generator().manual_seed(seed))


# --- augmentation -------------------------------------------------------------------------
def test_shift_keeps_shape_and_dtype_and_augment_gives_float():
    obs = images()
    shifted = random_shift(obs, 4, torch.Generator().manual_seed(0))
    assert shifted.shape == obs.shape and shifted.dtype == torch.uint8
    for intensity in (0.0, 0.05):
        out = augment(obs, 4, intensity, torch.Generator().manual_seed(0))
        assert out.shape == obs.shape and out.dtype == torch.float32


def test_shift_of_zero_is_the_identity():
    obs = images()
    assert torch.equal(random_shift(obs, 0, torch.Generator().manual_seed(3)), obs)
    assert torch.equal(augment(obs, 0, 0.0, torch.Generator().manual_seed(3)), obs.float())


def test_same_generator_state_gives_the_same_crops():
    obs = images()
    g = torch.Generator().manual_seed(7)
    state = g.get_state()
    first = augment(obs, 4, 0.05, g)
    g.set_state(state)
    assert torch.equal(augment(obs, 4, 0.05, g), first)
    assert not torch.equal(augment(obs, 4, 0.05, g), first)  # the generator moved on: new crops


def test_augmented_pixels_are_an_edge_padded_shift_of_the_originals():
    pad, obs = 3, images()
    out = random_shift(obs, pad, torch.Generator().manual_seed(1))
    padded = F.pad(obs.float(), (pad, pad, pad, pad), mode="replicate")  # DrQ's ReplicationPad2d
    h, w = obs.shape[-2:]
    offsets = []
    for b in range(obs.shape[0]):
        matches = [(dy, dx) for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)
                   if torch.equal(padded[b, :, dy:dy + h, dx:dx + w], out[b].float())]
        assert len(matches) == 1, (b, matches)  # exactly one crop of the padded image
        offsets += matches
    assert len(set(offsets)) > 4  # per-image offsets, not one shift for the whole batch


def test_intensity_scales_each_image_by_one_clipped_factor():
    obs = images().clamp(min=1)  # no zero pixels, so that every ratio is defined
    out = random_intensity(obs, 0.05, torch.Generator().manual_seed(0))
    ratio = out / obs.float()
    per_image = ratio.flatten(1)
    assert torch.allclose(per_image, per_image[:, :1].expand_as(per_image))  # one factor per image
    assert ((per_image[:, 0] >= 0.9 - 1e-6) & (per_image[:, 0] <= 1.1 + 1e-6)).all()  # 1 ± 2·0.05
    assert per_image[:, 0].std() > 0.01


# --- n-step returns in the memory ---------------------------------------------------------
def pixel(v: int) -> torch.Tensor:
    return torch.tensor([[v]], dtype=torch.uint8)


def step(memory, rows):
    """rows: one (obs, reward, terminated, truncated) per env; next obs = obs + 1, action = obs % 5."""
    obs = torch.cat([pixel(o) for o, *_ in rows])
    memory.add(obs, obs[:, 0].long() % 5, torch.tensor([r for _, r, _, _ in rows]), obs + 1,
               torch.tensor([t for *_, t, _ in rows]), torch.tensor([t for *_, t in rows]))


def stored(memory) -> list[tuple]:
    slots = (memory.head + torch.arange(len(memory))) % memory.capacity
    b = memory.gather(slots)
    return [(int(o), int(a), round(float(r), 6), int(o2), round(float(d), 6))
            for o, a, r, o2, d in zip(b.obs[:, 0], b.actions, b.rewards, b.next_obs[:, 0], b.discount)]


def test_n_step_transitions_by_hand_with_truncation_and_termination():
    """γ = 0.5, n = 3, two envs. Env 0: one episode of 5 steps (obs 0..4, rewards 1..5), truncated.
    Env 1: an episode of 2 steps (obs 100, 101, rewards 10, 20) that terminates, then a new one
    (obs 110.., rewards 30, 40, 50, ...) still running."""
    memory = ReplayMemory(50, (1,), gamma=0.5, n_step=3)
    F_, T_ = False, True
    step(memory, [(0, 1.0, F_, F_), (100, 10.0, F_, F_)])
    assert stored(memory) == []
    step(memory, [(1, 2.0, F_, F_), (101, 20.0, T_, F_)])
    # termination: the episode's steps are stored at once, without bootstrap (discount 0)
    assert stored(memory) == [(100, 0, 20.0, 102, 0.0), (101, 1, 20.0, 102, 0.0)]
    step(memory, [(2, 3.0, F_, F_), (110, 30.0, F_, F_)])
    step(memory, [(3, 4.0, F_, F_), (111, 40.0, F_, F_)])
    step(memory, [(4, 5.0, F_, T_), (112, 50.0, F_, F_)])
    assert stored(memory) == [
        (100, 0, 20.0, 102, 0.0), (101, 1, 20.0, 102, 0.0),
        (0, 0, 1 + 0.5 * 2 + 0.25 * 3, 3, 0.125),          # full window: R of 3 rewards, γ³, s_3
        (1, 1, 2 + 0.5 * 3 + 0.25 * 4, 4, 0.125),
        # truncation at obs 4: every pending step bootstraps from the last next obs (5) with γ^k
        (2, 2, 3 + 0.5 * 4 + 0.25 * 5, 5, 0.125), (3, 3, 4 + 0.5 * 5, 5, 0.25), (4, 4, 5.0, 5, 0.5),
        (110, 0, 30 + 0.5 * 40 + 0.25 * 50, 113, 0.125),
    ]
    assert [[int(o) for o, _, _ in w] for w in memory.windows] == [[], [111, 112]]  # env 1 in progress

    # the pending windows are part of the state: a restored memory goes on identically
    restored = ReplayMemory(50, (1,), gamma=0.5, n_step=3)
    restored.load_state_dict(torch.load(_saved(memory.state_dict())))
    for m in (memory, restored):
        step(m, [(20, 7.0, F_, F_), (113, 60.0, F_, T_)])
    assert stored(restored) == stored(memory)
    assert stored(memory)[-3:] == [(111, 1, 40 + 0.5 * 50 + 0.25 * 60, 114, 0.125),
                                   (112, 2, 50 + 0.5 * 60, 114, 0.25), (113, 3, 60.0, 114, 0.5)]


def _saved(state) -> io.BytesIO:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return buffer


def test_one_step_memory_stores_gamma_or_zero():
    memory = ReplayMemory(10, (1,), gamma=0.9)
    step(memory, [(0, 1.0, False, False), (1, 2.0, True, False), (2, 3.0, False, True)])
    assert stored(memory) == [(0, 0, 1.0, 1, 0.9), (1, 1, 2.0, 2, 0.0), (2, 2, 3.0, 3, 0.9)]


def test_changing_the_number_of_envs_mid_episode_is_refused():
    memory = ReplayMemory(10, (1,), gamma=0.9, n_step=2)
    step(memory, [(0, 1.0, False, False), (1, 1.0, False, False)])
    with pytest.raises(RuntimeError, match="number of envs"):
        step(memory, [(2, 1.0, False, False)])


def test_dqn_agent_target_uses_the_n_step_return_and_discount():
    agent = make_agent("dqn", (1, 84, 84), 4, DQNConfig(gamma=0.8, n_step=2), seed=0)
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (4, 1, 84, 84), dtype=torch.uint8, generator=g)
    no = torch.zeros(1, dtype=torch.bool)
    for t, r in enumerate([-1.0, -2.0, -3.0]):  # one env, truncated at the third step
        agent.observe(obs[t:t + 1], torch.tensor([t]), torch.tensor([r]), obs[t + 1:t + 2], no, torch.tensor([t == 2]))
    batch = agent.memory.gather(torch.arange(3))
    with torch.no_grad():
        v = agent.target_net(obs).max(dim=1).values.tolist()
    expected = [-1 - 0.8 * 2 + 0.64 * v[2], -2 - 0.8 * 3 + 0.64 * v[3], -3 + 0.8 * v[3]]
    assert agent.teaching_signal(batch).tolist() == pytest.approx(expected, abs=1e-5)


# --- the agent ------------------------------------------------------------------------------
def chain_steps(agent, env, steps, obs=None):
    """``steps`` env steps of the training loop's call order; returns (obs, actions, losses)."""
    obs = env.reset() if obs is None else obs
    record = []
    for _ in range(steps):
        actions = agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated = env.step(actions)
        agent.observe(obs, actions, reward, next_obs, terminated, truncated)
        agent.on_step_end()
        record.append((actions.tolist(), agent.last_loss))
        obs = env.reset() if bool(truncated.all()) else next_obs
    return obs, record


def test_drq_defaults_are_duel_double_dqn_with_adam_and_augmentation():
    c = DrQConfig()
    assert (c.double_dqn, c.optimizer, c.lr, c.adam_eps, c.loss, c.batch_size) == (True, "adam", 1e-4, 1.5e-4, "huber", 32)
    assert (c.target_update_interval, c.replay_ratio, c.epsilon_end, c.augment_pad) == (1, 1.0, 0.01, 4)
    assert AugDDPPConfig().augment_pad == c.augment_pad and AugDDPPConfig().augment_intensity == c.augment_intensity
    assert AugDDPPConfig().optimizer == "rmsprop" and AugDDPPConfig().eta == 1.0


def test_drq_augments_s_and_s_prime_every_step_and_never_caches(monkeypatch):
    calls = []

    def spy(obs, pad, intensity, generator):
        calls.append((obs.shape[0], pad, intensity))
        return augment(obs, pad, intensity, generator)

    monkeypatch.setattr(base, "augment", spy)
    agent = make_agent("drq", (1, 84, 84), 3, DrQConfig(batch_size=4, learning_starts=5, n_step=2), seed=0)
    chain_steps(agent, ChainEnv(num_envs=2, horizon=4), 6)
    steps = agent.stats()["gradient_steps"]
    assert steps == 12 - 5 + 1 and calls == [(4, 4, 0.05)] * int(2 * steps)
    assert not agent.memory.target_valid.any()  # y depends on the draw: nothing cached
    assert agent.stats()["target_syncs"] == steps  # C = 1


@pytest.mark.parametrize("algo, config, cached", [("duel_ddpp", DDPPConfig, True),
                                                  ("duel_ddpp_aug", AugDDPPConfig, False)])
def test_only_unaugmented_teaching_signals_are_cached(algo, config, cached):
    agent = make_agent(algo, (1, 84, 84), 3, config(batch_size=4), seed=0)
    chain_steps(agent, ChainEnv(horizon=4), 4)
    agent.fit_minibatch()
    assert bool(agent.memory.target_valid.any()) == cached


def test_drq_double_target_with_one_forward_pass_equals_the_two_network_target():
    agent = make_agent("drq", (1, 84, 84), 3, DrQConfig(batch_size=4, learning_starts=3, lr=1e-2), seed=0)
    chain_steps(agent, ChainEnv(horizon=4), 8)
    assert not agent.online_argmax and agent.stats()["gradient_steps"] > 0
    for p, q in zip(agent.net.parameters(), agent.target_net.parameters()):
        assert torch.equal(p, q)  # θ⁻ = θ after every step
    batch = agent.memory.gather(torch.arange(len(agent.memory)))
    with torch.no_grad():
        two_networks = dqn_target(agent.target_net(batch.next_obs), batch, agent.net(batch.next_obs))
    assert torch.equal(agent.teaching_signal(batch), two_networks)
    # with C > 1 the online network picks a' (double DQN proper)
    assert make_agent("drq", (1, 84, 84), 3, DrQConfig(target_update_interval=2)).online_argmax


def test_replay_ratio_sets_gradient_steps_per_transition():
    agent = make_agent("dqn", (1, 84, 84), 3, DQNConfig(learning_starts=4, batch_size=2, replay_ratio=0.5))
    counts = []
    for _ in range(9):
        chain_steps(agent, ChainEnv(horizon=1), 1)
        counts.append(agent.gradient_steps)
    assert counts == [0, 0, 0, 0, 1, 1, 2, 2, 3]  # floor(0.5·(t − 4 + 1)) after t transitions


def test_drq_resume_mid_episode_is_bit_identical():
    """A checkpoint taken while n-step windows are half full continues exactly."""
    cfg = DrQConfig(batch_size=4, learning_starts=6, n_step=3)  # 3 steps per env: windows complete
    env = ChainEnv(num_envs=2, horizon=6)
    agent = make_agent("drq", (1, 84, 84), 3, cfg, seed=5)
    obs, _ = chain_steps(agent, env, 8)  # 1 episode + 2 steps of the second
    assert [len(w) for w in agent.memory.windows] == [2, 2]
    buffer = _saved(agent.state_dict())
    state = (env.state.clone(), env.t, env.episodes)
    _, uninterrupted = chain_steps(agent, env, 9, obs)

    resumed = make_agent("drq", (1, 84, 84), 3, dataclasses.replace(cfg), seed=0)
    resumed.load_state_dict(torch.load(buffer))
    env.state, env.t, env.episodes = state
    _, after_resume = chain_steps(resumed, env, 9, obs)
    assert after_resume == uninterrupted and resumed.stats() == agent.stats()
    for a, b in zip(agent.net.state_dict().values(), resumed.net.state_dict().values()):
        assert torch.equal(a, b)


# --- registration -----------------------------------------------------------------------------
def test_run_config_cli_and_config_json_round_trip(tmp_path):
    cfg = tyro.cli(RunConfig, args=["--algo", "drq", "--drq.n-step", "5", "--ddpp-aug.eta", "2.0",
                                    "--out-root", str(tmp_path)])
    assert cfg.agent_config() is cfg.drq and cfg.drq.n_step == 5 and cfg.ddpp_aug.eta == 2.0
    assert type(RunConfig(algo="duel_ddpp_aug").agent_config()) is AugDDPPConfig
    RunFolder(cfg).write_config(torch.device("cpu"), start=0)
    assert load_run_config(cfg.run_dir) == cfg
    # a run folder written before the drq groups existed still loads (the new groups get defaults)
    record = json.loads((cfg.run_dir / "config.json").read_text())
    for group in ("drq", "ddpp_aug"):
        del record[group]
    (cfg.run_dir / "config.json").write_text(json.dumps(record))
    assert load_run_config(cfg.run_dir).drq == DrQConfig()


def test_sweep_passes_the_drq_groups_to_its_runs():
    grid = SweepConfig(tasks=["PlanarReach6-v1"], algos=["drq", "duel_ddpp_aug"], seeds="0-1",
                       drq=DrQConfig(n_step=4), ddpp_aug=AugDDPPConfig(augment_pad=2))
    jobs = grid.jobs()
    assert [(j.algo, j.seed) for j in jobs] == [("drq", 0), ("drq", 1), ("duel_ddpp_aug", 0), ("duel_ddpp_aug", 1)]
    assert jobs[0].agent_config().n_step == 4 and jobs[2].agent_config().augment_pad == 2
