"""rerun: a run trained again from its config.json reproduces it, and a difference is named."""

import csv
import json
from pathlib import Path

import pytest
import tyro

from ddpp_bench.agents import DDPPConfig, DQNConfig
from ddpp_bench.config import RunConfig
from ddpp_bench.evidence.rerun import RerunConfig, first_difference, rerun
from ddpp_bench.training import train


def test_rerun_reproduces_and_names_a_difference(tmp_path):
    original = RunConfig(task="PlanarReach6-v1", algo="ddpp", seed=3, iterations=2, episodes_per_iteration=2,
                         steps_per_episode=10, sim_backend="cpu", device="cpu", out_root=tmp_path / "published",
                         ddpp=DDPPConfig(batch_size=8, num_subproblems=1, min_steps=2, max_steps=4))
    train(original, progress=False)
    [(again, diff)] = rerun(RerunConfig(runs=(original.run_dir,), out_root=tmp_path / "again"))
    assert again == tmp_path / "again" / "PlanarReach6-v1" / "ddpp" / "seed_3"
    assert diff is None
    # a published value that the code does not give is named, with its iteration and column
    path = original.run_dir / "metrics.csv"
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    rows[1]["greedy_return"] = "-12.5"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    assert first_difference(original.run_dir, again).startswith("iteration 2, greedy_return: -12.5 in the original")
    # rerunning resumes the finished rerun (nothing trained) and compares again
    [(_, diff)] = rerun(RerunConfig(runs=(original.run_dir,), out_root=tmp_path / "again"))
    assert diff.startswith("iteration 2, greedy_return")


def test_rerun_refuses_the_original_folder_and_a_folder_without_settings(tmp_path):
    original = RunConfig(task="PlanarReach6-v1", algo="dqn", iterations=1, episodes_per_iteration=1,
                         steps_per_episode=5, sim_backend="cpu", device="cpu", out_root=tmp_path)
    train(original, progress=False)
    with pytest.raises(SystemExit, match="into the original's folder"):
        rerun(RerunConfig(runs=(original.run_dir,), out_root=tmp_path))
    with pytest.raises(SystemExit, match="config.json"):
        rerun(RerunConfig(runs=(Path(tmp_path / "nothing"),), out_root=tmp_path / "again"))


def test_rerun_cli_takes_run_folders_as_arguments():
    cfg = tyro.cli(RerunConfig, args=["a/seed_0", "b/seed_1", "--out-root", "x"])
    assert cfg.runs == (Path("a/seed_0"), Path("b/seed_1")) and cfg.out_root == Path("x")


def test_rerun_with_more_evaluation_episodes_trains_the_same(tmp_path):
    """Evaluation draws nothing from training's randomness: more greedy episodes change the
    greedy columns only."""
    original = RunConfig(task="PlanarReach6-v1", algo="dqn", iterations=2, episodes_per_iteration=2,
                         steps_per_episode=10, eval_episodes=1, sim_backend="cpu", device="cpu",
                         out_root=tmp_path / "published", dqn=DQNConfig(learning_starts=8, batch_size=8))
    train(original, progress=False)
    [(again, _)] = rerun(RerunConfig(runs=(original.run_dir,), out_root=tmp_path / "again", eval_episodes=3))
    read = lambda d: list(csv.DictReader(open(d / "metrics.csv", newline="")))
    for a, b in zip(read(original.run_dir), read(again)):
        for key in a:
            if not key.startswith("greedy") and key != "wall_seconds":
                assert a[key] == b[key], key
    assert int(a["gradient_steps"]) > 0
    assert json.loads((again / "config.json").read_text())["eval_episodes"] == 3
