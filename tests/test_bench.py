"""The throughput benchmarks end to end on tiny settings (the GPU check runs these same CLIs)."""

import subprocess
import sys
from pathlib import Path

import pytest

from ddpp_bench.bench.collect import CollectBenchConfig
from ddpp_bench.bench.collect import main as collect_main
from ddpp_bench.bench.env import EnvBenchConfig
from ddpp_bench.bench.env import main as env_main
from ddpp_bench.bench.learner import LearnerBenchConfig
from ddpp_bench.bench.learner import main as learner_main
from ddpp_bench.io import read_csv

REPO = Path(__file__).resolve().parent.parent


def test_env_bench_writes_a_row_per_env_count(tmp_path):
    rows = env_main(EnvBenchConfig(task="PlanarReach6-v1", num_envs=[1, 2], sim_backend="cpu", repeats=2,
                                   steps=10, anchor="none", out_dir=tmp_path))
    saved = read_csv(tmp_path / "env_PlanarReach6-v1_cpu.csv")
    assert [int(r["num_envs"]) for r in saved] == [1, 2] == [r["num_envs"] for r in rows]
    assert all(float(r["min_steps_per_s"]) <= float(r["median_steps_per_s"]) <= float(r["max_steps_per_s"])
               for r in saved)
    assert all(float(r["median_steps_per_s"]) > 0 for r in saved)


def test_env_bench_times_the_torch_path_alone(tmp_path):
    env_main(EnvBenchConfig(task="PlanarReach15-v1", num_envs=[1, 64], sim_backend="torch", repeats=1, steps=3,
                            out_dir=tmp_path))
    saved = read_csv(tmp_path / "env_PlanarReach15-v1_torch.csv")
    assert [(r["sim_backend"], r["anchor_task"]) for r in saved] == [("torch", "none")] * 2


@pytest.mark.slow
def test_collect_bench_compares_worker_counts(tmp_path):
    rows = collect_main(CollectBenchConfig(task="PlanarReach6-v1", algo="dqn", episodes=2, steps_per_episode=5,
                                           num_envs=2, num_workers=[0, 1], repeats=2, sim_backend="cpu",
                                           out_dir=tmp_path))
    saved = read_csv(tmp_path / "collect_PlanarReach6-v1_cpu.csv")
    assert [int(r["workers"]) for r in saved] == [0, 1] == [r["workers"] for r in rows]
    assert all(float(r["speedup"]) > 0 and float(r["parallel_s_median"]) > 0 for r in saved)
    with pytest.raises(ValueError, match="must divide"):
        collect_main(CollectBenchConfig(episodes=5, num_envs=2, out_dir=tmp_path))


@pytest.mark.slow
def test_learner_bench_with_the_roof_variants(tmp_path):
    algos = ["dqn", "ddpp", "drq", "duel_ddpp_aug"]
    learner_main(LearnerBenchConfig(algos=algos, steps=3, repeats=1, memory_samples=60, batch_size=8,
                                    device="cpu", out_dir=str(tmp_path)))
    rows = read_csv(tmp_path / "learner_cpu.csv")
    assert [r["algo"] for r in rows] == algos and all(float(r["roof_over_agent"]) > 0 for r in rows)
    learner_main(LearnerBenchConfig(algos=["dqn"], steps=2, repeats=1, memory_samples=30, batch_size=4,
                                    device="cpu", out_dir=str(tmp_path), roof_variants=["compiled", "bf16"]))
    (row,) = read_csv(tmp_path / "learner_cpu_compiled_bf16.csv")
    assert all(float(row[f"{v}_roof_steps_per_s"]) > 0 and float(row[f"{v}_over_eager"]) > 0 for v in ("compiled", "bf16"))
    with pytest.raises(ValueError, match="unknown"):
        LearnerBenchConfig(algos=["ppo"])
    with pytest.raises(ValueError, match="each variant once"):
        LearnerBenchConfig(roof_variants=["bf16", "bf16"])


def test_bench_cli_lists_its_subcommands():
    out = subprocess.run([sys.executable, "-m", "ddpp_bench.bench", "--help"], capture_output=True, text=True,
                         cwd=REPO, check=True).stdout
    for command in ("env", "learner", "collect", "population"):
        assert command in out


def test_cloth_bench_rows_name_the_device_and_count_the_ops(tmp_path):
    from ddpp_bench.bench.cloth import ClothBenchConfig
    from ddpp_bench.bench.cloth import main as cloth_main

    out = tmp_path / "cloth.csv"
    [row] = cloth_main(ClothBenchConfig(envs=[1], reps=1, out=out))
    assert out.read_text().splitlines()[0].startswith("envs,compile,render,device")
    assert row["device"] and row["aten_ops_per_action"] > 1000 and row["actions_per_s"] > 0


def test_cloth_bench_times_a_baseline_commits_cloth_alternately(tmp_path):
    from ddpp_bench.bench.cloth import ClothBenchConfig
    from ddpp_bench.bench.cloth import main as cloth_main

    [row] = cloth_main(ClothBenchConfig(envs=[1], reps=2, baseline="HEAD", out=tmp_path / "cloth.csv"))
    assert row["baseline"] == "HEAD" and row["baseline_median_ms"] > 0 and row["speedup"] > 0
    with pytest.raises(SystemExit, match="no-such-revision"):
        cloth_main(ClothBenchConfig(envs=[1], reps=1, baseline="no-such-revision"))


@pytest.mark.slow
def test_population_bench_times_both_learners_against_one_seed(tmp_path):
    from ddpp_bench.bench.population import PopulationBenchConfig, run

    rows = run(PopulationBenchConfig(algos=["dqn"], seeds=[1, 2], iterations=1, threads=1, out_dir=tmp_path))
    assert [(r["seeds"], r["learner"]) for r in rows] == [(1, "per_seed"), (1, "population"), (2, "per_seed"),
                                                          (2, "population")]
    assert all(r["wall_s"] > 0 and r["peak_rss_mib"] > 0 and r["threads"] == 1 for r in rows)
    assert [r["wall_over_one_seed"] for r in rows[:2]] == [1.0, 1.0] and rows[0]["rss_mib_per_extra_seed"] == ""
    assert read_csv(tmp_path / "population_cpu.csv")[3]["learner"] == "population"
    table = (tmp_path / "population_cpu.md").read_text()
    assert table.count("\n| dqn | ") == 4 and "| dqn | population | 2 |" in table
    with pytest.raises(ValueError, match=r"seeds=\[2, 2\]: a value is given twice"):
        PopulationBenchConfig(seeds=[2, 2])


def test_the_published_population_bench_table_is_its_csv_and_says_what_docs_say():
    from ddpp_bench.bench.population import markdown

    paths = sorted((REPO / "results" / "bench").glob("population_*.csv"))
    assert paths
    for csv_path in paths:
        assert csv_path.with_suffix(".md").read_text() == markdown(read_csv(csv_path)), csv_path
    rows = read_csv(REPO / "results" / "bench" / "population_cpu.csv")
    at = {(r["algo"], r["learner"], int(r["seeds"])): r for r in rows}
    for algo, goal in (("dqn", 3), ("ddpp", 4)):  # docs/benchmarks.md, "Seeds as a population"
        per_seed, population = at[(algo, "per_seed", 10)], at[(algo, "population", 10)]
        assert float(population["last_iteration_s"]) > float(per_seed["last_iteration_s"])  # "slower ... for both"
        assert float(population["rss_mib_per_extra_seed"]) > float(per_seed["rss_mib_per_extra_seed"])
        assert min(float(per_seed["last_iteration_over_one_seed"]), float(population["last_iteration_over_one_seed"])) > goal
