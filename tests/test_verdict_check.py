"""verdict_check: retrains a claim's seeds and compares the verdicts, keeping other checks' rows."""

import pytest

from ddpp_bench.agents import DDPPConfig, DQNConfig
from ddpp_bench.config import RunConfig
from ddpp_bench.evidence.leaderboard import SCORES
from ddpp_bench.training import train
from ddpp_bench.io import atomic_write_csv, atomic_write_json, git_commit, read_csv
from ddpp_bench.machine import machine
from ddpp_bench.run_record import recorded_device_isa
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
    assert all(r[f"committed_{field}"] == r[f"rerun_{field}"] and r["match"] for r in rows
               for field in ("probability_of_improvement", "ci_low", "ci_high", "verdict"))
    assert {r["runs"] for r in rows} == {str(published)}  # outside an archive: the folder as given
    table, made_on = tmp_path / "check" / "verdict_check.csv", tmp_path / "check" / "verdict_check_made_on.csv"
    device, isa = recorded_device_isa(dict(machine=machine()))
    assert read_csv(made_on) == [dict(check="1", device=device, isa=isa, commit=git_commit(), reruns="2")]
    assert [(r["check"], r["score"]) for r in read_csv(table)] == [("1", score) for score in SCORES]
    assert (tmp_path / "check" / "PlanarReach6-v1" / "dqn" / "seed_0" / "metrics.csv").exists()
    # another check's rows stay (another claim, or this claim trained elsewhere); rerunning this
    # one replaces its own
    written = read_csv(table)
    other_claim = [dict(r, check="7", claim="mdqn > dqn") for r in written]
    elsewhere = [dict(r, check="8") for r in written]
    atomic_write_csv(table, other_claim + written + elsewhere, list(written[0]))
    atomic_write_csv(made_on, [dict(m, check=c) for m in read_csv(made_on) for c in ("7", "1")]
                     + [dict(m, check="8", isa="AVX2") for m in read_csv(made_on)], list(read_csv(made_on)[0]))
    check(cfg)
    assert [(r["check"], r["claim"]) for r in read_csv(table)] == (
        [("7", "mdqn > dqn")] * len(SCORES) + [("8", "ddpp > dqn")] * len(SCORES) + [("1", "ddpp > dqn")] * len(SCORES))
    assert [(m["check"], m["isa"]) for m in read_csv(made_on)] == [("7", isa), ("8", "AVX2"), ("1", isa)]
    with pytest.raises(SystemExit, match=r"seed_5/config.json: no such file"):
        check(VerdictCheckConfig(runs=published, task="PlanarReach6-v1", better="ddpp", worse="dqn", seeds="5",
                                 out_root=tmp_path / "check"))
    # the fixed subset's cloth runs are not in this folder: nothing is trained before that is said
    # the default subset's 12 runs: DDPP > DQN's 6 on PlanarReach6-v1 and Duel DDPP > Duel DQN's 6 on the cloth
    with pytest.raises(SystemExit, match=r"finished and intact, and 12 of 12 are not: \S+PlanarReach6-v1/ddpp/seed_2"
                                         r".*; and 7 more$"):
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
    epyc = "AMD EPYC (2 cores)"
    assert trained_by([tmp_path / "seed_0", tmp_path / "seed_1"]) == [
        dict(device=epyc, isa="AVX2", commit="ccc3333", reruns=1), dict(device=epyc, isa="AVX512", commit="aaa1111", reruns=1),
        dict(device=epyc, isa="AVX512", commit="bbb2222-dirty", reruns=1)]


def test_the_published_checks_are_what_their_kept_reruns_give():
    """results/verdict_check.csv, recomputed: every check whose reruns results/verdict_check/ still
    holds (they were trained by the machines and commits its verdict_check_made_on.csv rows name)
    is, score by score, what compare() gives from the committed runs and those reruns."""
    from pathlib import Path

    from ddpp_bench.evidence.claims import CLAIMS
    from ddpp_bench.evidence.verdict_check import _committed_runs, compare

    results = Path(__file__).resolve().parents[1] / "results"
    rows, made_on = read_csv(results / "verdict_check.csv"), read_csv(results / "verdict_check_made_on.csv")
    recomputed = 0
    for number in dict.fromkeys(row["check"] for row in rows):
        published = [row for row in rows if row["check"] == number]
        first = published[0]
        pair = next(c for c in CLAIMS if c.name == first["claim"])
        claim = CheckedClaim(first["task"], pair.better, pair.worse, first["seeds"])
        cfg = VerdictCheckConfig(runs=results / first["runs"])
        committed = _committed_runs(cfg.runs, claim)
        again = _committed_runs(results / "verdict_check" / first["runs"], claim)
        reruns = [d for dirs in again.values() for d in dirs]
        machines = [dict(device=m["device"], isa=m["isa"], commit=m["commit"], reruns=int(m["reruns"]))
                    for m in made_on if m["check"] == number]
        if not all(d.exists() for d in reruns) or trained_by(reruns) != machines:
            continue  # its reruns were retrained since, by another check, or not kept
        computed, computed_made_on = compare(cfg, claim, committed, again)
        assert computed_made_on == machines
        assert [{k: str(v) for k, v in row.items()} for row in computed] == [
            {k: v for k, v in row.items() if k != "check"} for row in published], f"check {number}"
        recomputed += 1
    assert recomputed >= 13  # all but the two AVX2 checks, whose reruns were not kept
