"""Adding an agent is its module, its config and one registry entry (docs/agents.md): a toy agent
defined and registered here trains through the runner and is scored by the leaderboard, with no
other file of the package touched."""

import pytest

from ddpp_bench.agents import REGISTRY, AgentEntry, DQNConfig, agent_class, config_type
from ddpp_bench.agents.dqn import DQNAgent
from ddpp_bench.config import RunConfig
from ddpp_bench.evidence.leaderboard import LeaderboardConfig, build
from ddpp_bench.io import read_csv
from ddpp_bench.training import train


class AlwaysExploringDQNAgent(DQNAgent):
    """A toy: DQN whose ε never decays (uniform actions throughout), to tell its runs apart."""

    @property
    def epsilon(self) -> float:
        return 1.0


@pytest.fixture
def toy_registered(monkeypatch):
    monkeypatch.setitem(REGISTRY, "toy_dqn", AgentEntry(DQNConfig, f"{__name__}:AlwaysExploringDQNAgent", "dqn",
                                                        "Toy DQN"))
    return "toy_dqn"


def test_a_registry_entry_is_all_the_runner_and_the_leaderboard_need(toy_registered, tmp_path):
    assert agent_class(toy_registered) is AlwaysExploringDQNAgent and config_type(toy_registered) is DQNConfig
    tiny = dict(task="PlanarReach6-v1", episodes_per_iteration=2, steps_per_episode=10, iterations=2,
                dqn=DQNConfig(learning_starts=8, batch_size=8), out_root=tmp_path, sim_backend="torch", device="cpu")
    for seed in (0, 1):
        rows = train(RunConfig(algo=toy_registered, seed=seed, **tiny), progress=False)
        assert len(rows) == 2 and rows[-1]["gradient_steps"] > 0
    build(LeaderboardConfig(runs=tmp_path, plots=False, bootstrap_reps=200))
    [row] = [r for r in read_csv(tmp_path / "leaderboard.csv") if r["algo"] == toy_registered]
    assert row["seeds"] == "2" and row["final_greedy_return_iqm"] != ""


def test_an_unregistered_agent_is_refused_naming_the_registered_ones():
    with pytest.raises(ValueError, match=r"unknown algo 'toy_dqn'; valid: dqn, duel_dqn, ddpp"):
        RunConfig(algo="toy_dqn")
