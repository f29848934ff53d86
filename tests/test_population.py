"""The population learner: K agents' gradient steps as one batch, each member as it would be alone."""

import dataclasses
import json

import pytest
import torch

from ddpp_bench.agents import REGISTRY, BootstrappedDQNConfig, DDPPConfig, DQNConfig, MDQNConfig, make_agent
from ddpp_bench.agents.population import PER_MEMBER, Population
from ddpp_bench.config import RunConfig
from ddpp_bench.training import train_seeds

OBS = (1, 84, 84)
DQN = DQNConfig(learning_starts=8, batch_size=8, target_update_interval=5)
DDPP = DDPPConfig(batch_size=8, min_steps=2, max_steps=6, num_subproblems=2)


def agents(algo, config, seeds):
    return [make_agent(algo, OBS, 30, config, "cpu", seed) for seed in seeds]


def feed(groups, transitions, step=None, seed=0):
    """The same random transitions to every agent of every group; ``step(group)`` after each."""
    g = torch.Generator().manual_seed(seed)
    no = torch.zeros(1, dtype=torch.bool)
    for _ in range(transitions):
        obs, next_obs = (torch.randint(0, 255, (1, *OBS), dtype=torch.uint8, generator=g) for _ in range(2))
        action, reward = torch.randint(0, 30, (1,), generator=g), torch.randn(1, generator=g)
        for group in groups:
            for agent in group:
                agent.observe(obs, action, reward, next_obs, no, no)
            if step is not None:
                step(group)


def largest_difference(a, b) -> float:
    return max((p - q).abs().max().item() for p, q in zip(a.net.parameters(), b.net.parameters()))


def same_bits(a, b) -> bool:
    return all(torch.equal(p, q) for p, q in zip(a.net.parameters(), b.net.parameters()))


def test_a_dqn_member_learns_as_it_would_alone_to_float_rounding_and_never_depends_on_the_others():
    alone, two, three, three_again = (agents("dqn", DQN, seeds) for seeds in (range(3), range(2), range(3), range(3)))
    learners = {id(g): Population(g) for g in (two, three, three_again)}

    def step(group):
        if id(group) in learners:
            learners[id(group)].on_step_end()
        else:
            for agent in group:
                agent.on_step_end()

    feed([alone, two, three, three_again], 20, step)
    for solo, member in zip(alone, three):
        assert solo.gradient_steps == member.gradient_steps == 13 and solo.target_syncs == member.target_syncs == 2
        assert torch.equal(solo.generator.get_state(), member.generator.get_state())  # the same draws
        assert 0 < largest_difference(solo, member) < 1e-4  # batched kernels sum in another order
        assert solo.last_loss == pytest.approx(member.last_loss, rel=1e-3)
    assert all(same_bits(a, b) for a, b in zip(three, three_again))  # deterministic
    assert all(same_bits(a, b) for a, b in zip(two, three))  # a member is the same whoever else is in it


def test_ddpp_members_solve_each_sub_problem_until_their_own_test_ends_it_the_finished_masked():
    quick = dataclasses.replace(DDPP, threshold=1e9)  # converges at min_steps; DDPP's threshold caps at max_steps
    alone = agents("ddpp", DDPP, [0]) + agents("ddpp", quick, [1])
    members = agents("ddpp", DDPP, [0]) + agents("ddpp", quick, [1])
    feed([alone, members], 10)
    for agent in alone:
        agent.on_episode_end(1)
    Population(members).on_episode_end(1)
    for solo, member in zip(alone, members):
        assert (solo.gradient_steps, solo.subproblems, solo.subproblem_cap_hits, solo.target_syncs) == \
            (member.gradient_steps, member.subproblems, member.subproblem_cap_hits, member.target_syncs)
        assert torch.equal(solo.generator.get_state(), member.generator.get_state())
        assert largest_difference(solo, member) < 1e-4
    assert [m.gradient_steps for m in members] == [12, 4] and [m.masked_steps for m in members] == [0, 8]


def test_a_bootstrapped_ensemble_batches_with_its_masks():
    config = BootstrappedDQNConfig(learning_starts=8, batch_size=8, heads=3)
    alone, members = agents("bootstrapped_dqn", config, range(2)), agents("bootstrapped_dqn", config, range(2))
    population = Population(members)
    feed([alone, members], 12, lambda group: population.on_step_end() if group is members
         else [agent.on_step_end() for agent in group])
    for solo, member in zip(alone, members):
        assert solo.gradient_steps == member.gradient_steps > 0 and largest_difference(solo, member) < 1e-4
        # the frozen prior functions stay as they were
        prior = dict(member.net.named_parameters())["prior_heads.weight"]
        assert torch.equal(prior, dict(solo.net.named_parameters())["prior_heads.weight"])


@pytest.mark.parametrize("algo, config, other, fragment", [
    ("dqn", DQN, dataclasses.replace(DQN, batch_size=16), "member 1 differs in batch_size (16 against member 0's 8)"),
    ("duel_ddpp", DDPP, dataclasses.replace(DDPP, eta=2.0), "member 1 differs in eta (2.0"),
    ("dqn", DQN, None, "member 1 differs in its algorithm (DDPPAgent against member 0's DQNAgent)"),
])
def test_members_that_cannot_be_batched_are_refused_naming_the_difference(algo, config, other, fragment):
    first = make_agent(algo, OBS, 30, config, "cpu", 0)
    second = make_agent("ddpp", OBS, 30, DDPP, "cpu", 1) if other is None else make_agent(algo, OBS, 30, other, "cpu", 1)
    with pytest.raises(ValueError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        Population([first, second])


def test_members_may_differ_in_the_numbers_that_enter_them_alone():
    Population(agents("dqn", DQN, [0]) + [make_agent("dqn", OBS, 30, dataclasses.replace(DQN, lr=1e-3, gamma=0.9), "cpu", 1)])
    Population(agents("ddpp", DDPP, [0]) + [make_agent("ddpp", OBS, 30, dataclasses.replace(DDPP, eta=2.0), "cpu", 1)])
    mdqn = MDQNConfig(learning_starts=8, batch_size=8)
    Population(agents("mdqn", mdqn, [0]) + [make_agent("mdqn", OBS, 30, dataclasses.replace(mdqn, tau=0.1, alpha=0.5),
                                                       "cpu", 1)])
    ensemble = BootstrappedDQNConfig(learning_starts=8, batch_size=8, heads=2)
    with pytest.raises(ValueError, match="differs in prior_scale"):  # it scales the network's output
        Population(agents("bootstrapped_dqn", ensemble, [0])
                   + [make_agent("bootstrapped_dqn", OBS, 30, dataclasses.replace(ensemble, prior_scale=3.0), "cpu", 1)])


def test_every_per_member_setting_is_a_setting_of_some_agent():
    """A misspelt name would let nothing through while claiming it does."""
    fields = {f.name for entry in REGISTRY.values() for f in dataclasses.fields(entry.config)}
    assert PER_MEMBER <= fields, sorted(PER_MEMBER - fields)


@pytest.mark.slow
def test_seeds_trained_as_a_population_keep_their_own_folders_and_name_the_population(tmp_path):
    def cfgs(root, population):
        return [RunConfig(task="PlanarReach6-v1", algo="ddpp", seed=seed, iterations=2, episodes_per_iteration=2,
                          steps_per_episode=6, sim_backend="cpu", device="cpu", out_root=root, population=population,
                          ddpp=DDPPConfig(batch_size=8, min_steps=2, max_steps=4)) for seed in (0, 1)]

    first = train_seeds(cfgs(tmp_path / "a", True), progress=False)
    again = train_seeds(cfgs(tmp_path / "b", True), progress=False)
    per_seed = train_seeds(cfgs(tmp_path / "c", False), progress=False)
    drop_wall = [[{k: v for k, v in row.items() if k != "wall_seconds"} for row in rows] for rows in first]
    assert drop_wall == [[{k: v for k, v in row.items() if k != "wall_seconds"} for row in rows] for rows in again]
    assert all(isinstance(row["masked_steps"], int) for rows in first for row in rows)
    assert all(row["masked_steps"] == "" for rows in per_seed for row in rows)
    for index, seed in enumerate((0, 1)):
        record = json.loads((tmp_path / "a" / "PlanarReach6-v1" / "ddpp" / f"seed_{seed}" / "config.json").read_text())
        assert record["population"] is True
        assert record["starts"][-1]["lockstep"] == dict(seeds=2, index=index, population=True)
        assert [r["samples"] for r in first[index]] == [r["samples"] for r in per_seed[index]]
