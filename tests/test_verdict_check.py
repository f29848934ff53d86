"""verdict_check: retrains a claim's seeds and compares the verdicts, keeping other checks' rows."""

import csv

import pytest

from ddpp_bench.agents import DDPPConfig, DQNConfig
from ddpp_bench.config import RunConfig
from ddpp_bench.evidence.leaderboard import SCORES
from ddpp_bench.training import train
from ddpp_bench.io import atomic_write_json, git_commit
from ddpp_bench.machine import machine
from ddpp_bench.run_record import machine_label
from ddpp_bench.evidence.verdict_check import (FIXED_SUBSET, CheckedClaim, VerdictCheckConfig, check, published_folder,
                                      trained_by)


def test_verdict_check_on_this_machine(tmp_path):
    published = tmp_path / "published"
    for algo in ("ddpp", "dqn"):
        for seed in (0,):
            train(RunConfig(task="PlanarReach6-v1", algo=algo, seed=seed, iterations=2, episodes_per_iteration=2,
                            steps_per_episode=8, sim_backend="cpu", device="cpu", out_root=published,
                            dqn=DQNConfig(learning_starts=8, batch_size=8),
                            ddpp=DDPPConfig(batch_size=8, min_steps=2, max_steps=3)), progress=False)
    cfg = VerdictCheckConfig(runs=published, task="PlanarReach6-v1", better="ddpp", worse="dqn", seeds="0",
                             out_root=tmp_path / "check", bootstrap_reps=2_000)
    rows = check(cfg)
    assert [r["score"] for r in rows] == list(SCORES)
    # the same machine and code: the reruns are the runs, so every estimate and verdict agrees
    assert all(r["committed"] == r["rerun"] and r["match"] for r in rows)
    assert {r["runs"] for r in rows} == {str(published)}  # outside an archive: the folder as given
    assert {(r["cpu"], r["commit"]) for r in rows} == {(machine_label(machine()), git_commit())}
    assert (tmp_path / "check" / "PlanarReach6-v1" / "dqn" / "seed_0" / "metrics.csv").exists()
    # another check's rows stay; rerunning this one replaces its own
    table = tmp_path / "check" / "verdict_check.csv"
    with open(table, newline="") as f:
        written = list(csv.DictReader(f))
    other = dict(written[0], claim="mdqn > dqn")
    with open(table, "a", newline="") as f:
        csv.DictWriter(f, fieldnames=list(other)).writerow(other)
    check(cfg)
    with open(table, newline="") as f:
        written = list(csv.DictReader(f))
    assert [r["claim"] for r in written] == ["mdqn > dqn"] + ["ddpp > dqn"] * len(SCORES)
    with pytest.raises(SystemExit, match=r"seed_5/config.json: no such file"):
        check(VerdictCheckConfig(runs=published, task="PlanarReach6-v1", better="ddpp", worse="dqn", seeds="5",
                                 out_root=tmp_path / "check"))
    # the fixed subset's cloth runs are not in this folder: nothing is trained before that is said
    with pytest.raises(SystemExit, match="no finished run.*FlipCloth-v0"):
        check(VerdictCheckConfig(runs=published, out_root=tmp_path / "subset"))
    assert not (tmp_path / "subset").exists()


def test_a_claim_is_named_whole_or_the_fixed_subset_is_checked():
    assert VerdictCheckConfig().claims() == FIXED_SUBSET
    assert {c.task for c in FIXED_SUBSET} == {"PlanarReach6-v1", "FlipCloth-v0"}
    named = VerdictCheckConfig(task="FlipCloth-v0", better="drq", worse="ddpp", seeds="0-4")
    assert named.claims() == (CheckedClaim("FlipCloth-v0", "drq", "ddpp", "0-4"),)
    with pytest.raises(SystemExit, match="--worse, --seeds missing"):
        VerdictCheckConfig(task="FlipCloth-v0", better="drq").claims()


def test_a_published_folder_is_named_as_the_verdict_tables_name_it(tmp_path):
    assert published_folder(tmp_path / "results" / "final" / "paper") == "final/paper"
    assert published_folder(tmp_path / "results" / "old" / "results" / "final" / "cloth_transfer") == "final/cloth_transfer"
    assert published_folder(tmp_path / "mine") == str(tmp_path / "mine")


def test_a_check_names_what_trained_its_reruns_not_the_checkout(tmp_path):
    avx2 = dict(cpu="AMD EPYC (2 cores)", device="AMD EPYC (2 cores)", torch_cpu_capability="AVX2")
    avx512 = dict(avx2, torch_cpu_capability="AVX512")
    runs = {"seed_0": [("aaa1111", False, avx512, "2026-12-24T01:00:00+00:00"),
                       ("bbb2222", True, avx512, "2026-12-25T01:00:00+00:00")],  # resumed at other code
            "seed_1": [("ccc3333", False, avx2, "2026-12-23T01:00:00+00:00")]}
    for name, starts in runs.items():
        atomic_write_json(tmp_path / name / "config.json", {
            "task": "PlanarReach6-v1", "algo": "dqn", "iterations": 2,
            "starts": [dict(commit=c, dirty=d, machine=m, time=t, iteration=0) for c, d, m, t in starts]})
    assert trained_by([tmp_path / "seed_0", tmp_path / "seed_1"]) == (
        "AMD EPYC (2 cores), AVX2; AMD EPYC (2 cores), AVX512", "ccc3333 and aaa1111 and bbb2222-dirty")
