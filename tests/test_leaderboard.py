"""Leaderboard statistics (rliable IQM intervals, probability of improvement, claims, profiles)
on synthetic metrics with known answers."""

import json
from pathlib import Path

import numpy as np
import pytest

from ddpp_bench.io import atomic_write_csv, read_csv
from ddpp_bench.evidence.leaderboard import CLAIM_FIELDS, FIELDS, LeaderboardConfig, build
from ddpp_bench.evidence.stats import iqm_interval
from ddpp_bench.run_folder import metric_fields

REACH, CLOTH = "PlanarReach6-v1", "FlipCloth-v0"
# The IQM drops the lowest and highest quarter: (2 + 3 + 4 + 5) / 4 = 3.5 here (the mean is 2.5).
SKEWED = [-100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 99.0]


def write_run(runs: Path, task: str, algo: str, seed: int, greedy: list[float], train: list[float] | None = None,
              iterations: int | None = None, **record) -> Path:
    """A run folder whose greedy return per iteration is ``greedy``, its training return ``train``
    (default: the same), planned for ``iterations`` (default: those), its config.json holding
    ``record`` too (made before protocols were named, unless it names one)."""
    rows = [dict.fromkeys(metric_fields(task), "") | dict(
        iteration=i + 1, samples=150 * (i + 1), train_return_mean=t, train_return_std=0.0, greedy_return=g,
        gradient_steps=100 * (i + 1), wall_seconds=1.0) for i, (g, t) in enumerate(zip(greedy, train or greedy))]
    folder = runs / task / algo / f"seed_{seed}"
    atomic_write_csv(folder / "metrics.csv", rows, metric_fields(task))
    record = dict(task=task, algo=algo, seed=seed, iterations=iterations or len(greedy)) | record
    (folder / "config.json").write_text(json.dumps(record))
    return folder


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    reference = runs / "reference.csv"
    reference.write_text("task,policy,episodes,return_mean,return_std,settings\n"
                         f"{REACH},random,1000,-12.0,1.0,\n{REACH},never_move,1,-9.51,0.0,\n"
                         f"{REACH},planner,1,-6.0,0.0,\n{CLOTH},random,100,3.5,0.6,\n")
    for seed in range(4):  # every seed the same curve: -10 then -9 (final -9, AUC -9.5)
        write_run(runs, REACH, "duel_ddpp", seed, [-10.0, -9.0])
    for seed, final in enumerate(SKEWED):  # ddpp far above dqn; duel_ddpp's finals all -9
        write_run(runs, REACH, "ddpp", seed, [-11.0, -8.0 + final / 1000], commit="abc1234",
                  **(dict(hardware="AMD EPYC (2 cores)", machine=dict(
                      device="AMD EPYC (2 cores)", cpu="AMD EPYC (2 cores)",
                      torch_cpu_capability="AVX2" if seed < 3 else "AVX512")) if seed < 6
                     else dict(hardware="Intel(R) Xeon(R) Processor (2 cores)")))
        write_run(runs, REACH, "dqn", seed, [-11.0, -11.0 + final / 1000])
    for seed in range(3):  # duel_ddpp's finals below duel_dqn's, its AUCs (13, 13.5, 14) above (12.5, 13, 13.5),
        # its training AUCs (10 + seed) all below duel_dqn's (12 + seed / 2)
        write_run(runs, CLOTH, "duel_ddpp", seed, [20.0, 6.0 + seed], train=[8.0, 12.0 + 2 * seed])
        write_run(runs, CLOTH, "duel_dqn", seed, [5.0, 20.0 + seed], train=[12.0, 12.0 + seed])
    write_run(runs, CLOTH, "mdqn", 0, [4.0, *SKEWED])  # IQM over seeds, not over iterations
    for seed in range(3):  # the modern peer: above every ddpp and duel_ddpp seed
        write_run(runs, REACH, "drq", seed, [-11.0, -7.0])
    cfg = LeaderboardConfig(runs=runs, reference=reference, bootstrap_reps=500)
    build(cfg)
    table = {(r["task"], r["algo"]): r for r in read_csv(runs / "leaderboard.csv")}
    claims = {(r["task"], r["claim"], r["score"]): r for r in read_csv(runs / "claims.csv")}
    return cfg, table, claims


def test_identical_seeds_give_a_zero_width_interval_at_their_value(board):
    _, table, _ = board
    row = {k: float(v) for k, v in table[(REACH, "duel_ddpp")].items() if k.endswith(("_iqm", "_low", "_high"))}
    assert row["final_greedy_return_iqm"] == row["final_greedy_return_iqm_ci_low"] == row[
        "final_greedy_return_iqm_ci_high"] == pytest.approx(-9.0)
    assert row["auc_greedy_return_iqm_ci_low"] == row["auc_greedy_return_iqm_ci_high"] == pytest.approx(-9.5)
    # normalized: (-9 + 12) / (-6 + 12)
    assert row["normalized_score_iqm_ci_low"] == row["normalized_score_iqm_ci_high"] == pytest.approx(0.5)
    assert row["normalized_auc_iqm"] == pytest.approx((-9.5 + 12) / 6, abs=1e-4)


def test_iqm_trims_the_outer_quarters_and_its_interval_contains_it(board):
    cfg, table, _ = board
    row = table[(REACH, "ddpp")]
    iqm, low, high = (float(row[f"final_greedy_return_iqm{end}"]) for end in ("", "_ci_low", "_ci_high"))
    assert iqm == pytest.approx(-8.0 + 3.5 / 1000, abs=1e-4) and low < iqm < high
    assert float(row["final_greedy_return_mean"]) == pytest.approx(-8.0 + np.mean(SKEWED) / 1000, abs=1e-4)
    # the normalized interval (mapped from the raw one) is what rliable gives on normalized scores
    normalized = (np.array([-8.0 + f / 1000 for f in SKEWED]) + 12.0) / 6.0
    direct = iqm_interval(normalized, cfg.bootstrap_reps, cfg.bootstrap_seed)
    assert [float(row[f"normalized_score_iqm{end}"]) for end in ("", "_ci_low", "_ci_high")] == pytest.approx(
        direct, abs=1e-4)
    assert float(table[(CLOTH, "mdqn")]["final_greedy_return_iqm"]) == pytest.approx(SKEWED[-1])
    assert [row[f"{p}_return"] for p in ("random", "never_move", "planner")] == ["-12.0", "-9.51", "-6.0"]
    cloth = table[(CLOTH, "duel_ddpp")]
    assert cloth["normalized_score_iqm"] == cloth["normalized_score_mean"] == "" and cloth["planner_return"] == ""
    assert list(cloth) == FIELDS


def test_claims_and_their_verdicts(board):
    cfg, _, claims = board
    assert list(next(iter(claims.values()))) == CLAIM_FIELDS
    better = claims[(REACH, "ddpp > dqn", "final_greedy_return")]  # every ddpp seed above every dqn seed
    assert float(better["probability_of_improvement"]) == float(better["ci_low"]) == 1.0
    assert better["verdict"] == "holds" and better["seeds_better"] == "8"
    # what it rests on: the draws, and where each algorithm's runs were made
    assert better["bootstrap_draws"] == "500"
    # one model name with two instruction sets is two machines; a run without a machine record names its device
    made_on = read_csv(cfg.runs / "made_on.csv")
    assert [(r["device"], r["isa"], r["commit"], r["runs"]) for r in made_on if (r["task"], r["algo"]) == (REACH, "ddpp")] == [
        ("AMD EPYC (2 cores)", "AVX2", "abc1234", "3"), ("AMD EPYC (2 cores)", "AVX512", "abc1234", "3"),
        ("Intel(R) Xeon(R) Processor (2 cores)", "", "abc1234", "2")]
    assert [(r["device"], r["isa"], r["commit"], r["runs"]) for r in made_on if (r["task"], r["algo"]) == (REACH, "dqn")] == [
        ("?", "", "?", "8")]  # runs whose record names neither
    # duel_ddpp's AUC (-9.5 every seed) beats only ddpp's lowest, -9.5 - 100/2000: P = 1/8
    below = claims[(REACH, "duel_ddpp > ddpp", "auc_greedy_return")]
    assert float(below["probability_of_improvement"]) == 0.125 and float(below["ci_high"]) < 0.5
    assert below["verdict"] == "refuted"
    worse = claims[(CLOTH, "duel_ddpp > duel_dqn", "final_greedy_return")]
    assert float(worse["probability_of_improvement"]) == 0.0 and worse["verdict"] == "refuted"
    # AUCs: pairs won 1 + 2 + 3 and tied 1 + 1 of 9: P = 7/9, too few seeds to tell
    unsure = claims[(CLOTH, "duel_ddpp > duel_dqn", "auc_greedy_return")]
    assert float(unsure["probability_of_improvement"]) == pytest.approx(7 / 9, abs=1e-4)
    assert float(unsure["ci_low"]) < 0.5 < float(unsure["ci_high"]) and unsure["source"] == "Fig. 9"
    assert unsure["verdict"] == "undecided" and unsure["verdict_holm"] == "undecided"
    # seeds all on one side: every bootstrap draw agrees (p = 0), which survives the family's correction
    assert worse["verdict_holm"] == "refuted" and better["verdict_holm"] == "holds" and float(worse["p_value"]) == 0
    # the family's verdict is never bolder than the claim's own
    for claim in claims.values():
        assert claim["verdict_holm"] == "undecided" or claim["verdict"] == claim["verdict_holm"]
    # the training episodes' AUC (what the paper's curves plot) is its own score: 10, 11, 12 against 12, 12.5, 13
    trained = claims[(CLOTH, "duel_ddpp > duel_dqn", "auc_train_return")]
    assert float(trained["probability_of_improvement"]) == pytest.approx(0.5 / 9, abs=1e-4)
    peer = claims[(REACH, "drq > duel_ddpp", "final_greedy_return")]
    assert float(peer["probability_of_improvement"]) == 1.0 and peer["source"] == "modern peer"
    # a claim is tested only on the tasks that have runs of both of its algorithms (no mdqn on
    # reaching, no drq on the cloth, no duel_ddpp_aug anywhere)
    assert {(task, claim) for task, claim, _ in claims} == {
        (REACH, "ddpp > dqn"), (REACH, "duel_ddpp > dqn"), (REACH, "duel_ddpp > ddpp"), (REACH, "drq > ddpp"),
        (REACH, "drq > duel_ddpp"), (CLOTH, "duel_ddpp > duel_dqn")}
    # "stably improved" is its own score, tested on DDPP > DQN only: ddpp never falls, dqn's seed 0
    # falls by 0.1 (-11 to -11.1) and the others do not; ties count half: P = (8 + 7 * 8 / 2) / 64
    stable = claims[(REACH, "ddpp > dqn", "greedy_stability")]
    assert float(stable["probability_of_improvement"]) == pytest.approx(36 / 64, abs=1e-4)
    assert {score for task, claim, score in claims if score == "greedy_stability"} == {"greedy_stability"}
    assert [key for key in claims if key[2] == "greedy_stability"] == [(REACH, "ddpp > dqn", "greedy_stability")]


@pytest.mark.slow
def test_profiles_plotted_and_everything_reproducible(board):
    cfg, _, _ = board
    for task in (REACH, CLOTH):
        assert (cfg.runs / "plots" / f"{task}_profile.png").stat().st_size > 10_000
    before = {name: (cfg.runs / name).read_bytes() for name in ("leaderboard.csv", "claims.csv", "leaderboard.md")}
    np.random.seed(123)
    state = np.random.get_state()[1].copy()
    build(LeaderboardConfig(runs=cfg.runs, reference=cfg.reference, bootstrap_reps=500, plots=False))
    assert np.array_equal(np.random.get_state()[1], state), "the bootstrap left numpy's global RNG moved"
    assert {name: (cfg.runs / name).read_bytes() for name in before} == before
    with pytest.raises(ValueError, match=r"bootstrap_reps must be in \[100, 1000000\]"):
        LeaderboardConfig(bootstrap_reps=0)


def test_the_markdown_tables_quote_the_csvs(board):
    cfg, _, _ = board
    text = (cfg.runs / "leaderboard.md").read_text()
    blocks = text.split("\n\n")
    header = next(i for i, block in enumerate(blocks) if block.startswith(f"**{REACH}**"))
    assert blocks[header] == f"**{REACH}** (paper, 300 samples)"
    rows = [line.split(" | ") for line in blocks[header + 1].splitlines()[2:]]
    # best normalized IQM first: drq (-7: 0.83), ddpp (about -8: 0.67), duel_ddpp (-9: 0.5), dqn (-11)
    assert [r[0].strip("| ") for r in rows[:4]] == ["drq", "ddpp", "duel_ddpp", "dqn"]
    assert rows[2][1:5] == ["4", "−9.00 [−9.00, −9.00]", "0.50 [0.50, 0.50]", "0.42 [0.42, 0.42]"]
    assert (f"| {REACH} | ddpp > dqn | Figs. 5-6 | 8+8 | " + " | ".join(["1.00 [1.00, 1.00] holds / holds"] * 4)
            + " |") in text
    assert f"| {CLOTH} | duel_ddpp > duel_dqn | Fig. 9 | 3+3 | 0.00 [0.00, 0.00] refuted / refuted | " in text


def test_rows_and_claims_carry_the_protocol_and_one_task_never_mixes_two(board, tmp_path):
    _, table, claims = board
    assert {r["protocol"] for r in table.values()} == {"paper"}  # no protocol recorded: made before protocols
    assert {r["protocol"] for r in claims.values()} == {"paper"}
    for seed, protocol in enumerate(("paper", "planner_demos")):
        write_run(tmp_path, REACH, "dqn", seed, [-10.0, -9.0], protocol=protocol)
    with pytest.raises(SystemExit, match="mixes runs of protocols paper, planner_demos"):
        build(LeaderboardConfig(runs=tmp_path, reference=board[0].reference, plots=False))


def test_a_run_counts_only_where_its_record_says_it_lies_and_unfinished_ones_are_left_out(board, tmp_path, capsys):
    import shutil

    reference = board[0].reference
    kept = write_run(tmp_path, REACH, "dqn", 0, [-10.0, -9.0])
    (tmp_path / CLOTH / "dqn").mkdir(parents=True)
    shutil.copytree(kept, tmp_path / CLOTH / "dqn" / "seed_7")  # a reaching run under the cloth, under another seed
    write_run(tmp_path, REACH, "dqn", 1, [-10.0, -9.5, -9.0], iterations=14)  # 3 of 14 iterations
    build(LeaderboardConfig(runs=tmp_path, reference=reference, plots=False))
    table = {(r["task"], r["algo"]): r for r in read_csv(tmp_path / "leaderboard.csv")}
    assert set(table) == {(REACH, "dqn")} and table[(REACH, "dqn")]["seeds"] == "1"
    err = capsys.readouterr().err
    assert "1 unfinished run(s) left out" in err
    assert (f"skipped: {tmp_path / CLOTH / 'dqn' / 'seed_7'}: config.json: records seed 0 of {REACH} dqn, but the folder "
            f"lies at {CLOTH}/dqn/seed_7") in err
    shutil.rmtree(tmp_path / CLOTH)
    metrics = tmp_path / REACH / "dqn" / "seed_1" / "metrics.csv"
    good = metrics.read_text()
    metrics.write_text(good + "4,garbage\n")  # corrupted: skipped, saying why, and the rest still read
    build(LeaderboardConfig(runs=tmp_path, reference=reference, plots=False))
    assert f"skipped: {metrics.parent}: metrics.csv: line 5 has the wrong number of columns" in capsys.readouterr().err
    assert read_csv(tmp_path / "leaderboard.csv") == [table[(REACH, "dqn")]]
    (listed,) = read_csv(tmp_path / "leaderboard_skipped.csv")
    assert (listed["run"], listed["file"]) == (str(metrics.parent), "metrics.csv")
    metrics.write_text(good)  # mended: the list goes
    build(LeaderboardConfig(runs=tmp_path, reference=reference, plots=False))
    assert not (tmp_path / "leaderboard_skipped.csv").exists()


def test_a_narrower_rerun_refuses_to_replace_rows_it_did_not_compute(board, tmp_path, capsys):
    cfg = board[0]
    before = {name: (cfg.runs / name).read_bytes() for name in ("leaderboard.csv", "claims.csv", "leaderboard.md")}
    with pytest.raises(SystemExit, match=r"leaderboard.csv holds 4 row\(s\) this command did not compute \(the first: task=PlanarReach6-v1"):
        build(LeaderboardConfig(runs=cfg.runs, reference=cfg.reference, tasks=[CLOTH], plots=False))
    assert {name: (cfg.runs / name).read_bytes() for name in before} == before  # nothing written
    # --out writes the narrower tables elsewhere
    build(LeaderboardConfig(runs=cfg.runs, reference=cfg.reference, tasks=[CLOTH], plots=False, out=tmp_path / "mine"))
    assert {r["task"] for r in read_csv(tmp_path / "mine" / "leaderboard.csv")} == {CLOTH}
    assert {name: (cfg.runs / name).read_bytes() for name in before} == before


@pytest.mark.parametrize("failing", ["profile_figure", "markdown_tables"])
def test_a_build_that_fails_half_way_writes_nothing(board, tmp_path, monkeypatch, failing):
    """Every table, the Markdown and the figures are made before any is written: a failure in
    the last of them leaves the earlier build's files as they were."""
    from ddpp_bench.evidence import leaderboard

    cfg = board[0]
    out = tmp_path / "board"
    build(LeaderboardConfig(runs=cfg.runs, reference=cfg.reference, bootstrap_reps=500, out=out))
    before = {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}

    def fails(*args, **kwargs):
        raise RuntimeError("drawing failed")

    monkeypatch.setattr(leaderboard, failing, fails)
    with pytest.raises(RuntimeError, match="drawing failed"):
        build(LeaderboardConfig(runs=cfg.runs, reference=cfg.reference, bootstrap_reps=600, out=out))
    assert {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before


def test_runs_of_a_smaller_budget_are_left_out_saying_so(board, tmp_path, capsys):
    for seed in range(2):
        write_run(tmp_path, REACH, "dqn", seed, [-10.0, -9.0])
    write_run(tmp_path, REACH, "dqn", 2, [-10.0])  # a finished 1-iteration run beside 2-iteration ones
    write_run(tmp_path, REACH, "ddpp", 0, [-10.0])
    build(LeaderboardConfig(runs=tmp_path, reference=board[0].reference, plots=False))
    table = {(r["task"], r["algo"]): r for r in read_csv(tmp_path / "leaderboard.csv")}
    assert table[(REACH, "dqn")]["seeds"] == "2"
    err = capsys.readouterr().err
    assert "PlanarReach6-v1 dqn: 1 run(s) of fewer than 2 iterations left out (seed_2)" in err
    assert "ddpp > dqn not tested: their runs have 150 and 300 samples" in err
    assert read_csv(tmp_path / "claims.csv") == []


def test_the_largest_drop_is_the_largest_fall_between_consecutive_points():
    from ddpp_bench.evidence.collect import largest_drop

    assert largest_drop([1.0, 3.0, 2.5, 4.0, 1.0, 2.0]) == 3.0 and largest_drop([1.0, 2.0, 2.0]) == 0.0
    assert largest_drop([5.0]) == 0.0


def test_rewording_what_people_read_changes_no_stored_fact(board, tmp_path, monkeypatch):
    """The CSVs hold facts as typed columns and the Markdown is rendered from them: reword every
    rendering and the CSVs come out byte for byte the same, while the Markdown changes."""
    import dataclasses

    from ddpp_bench.evidence import report

    cfg, _, _ = board
    monkeypatch.setattr(report, "machines_text", lambda rows: "REWORDED")
    monkeypatch.setattr(report, "_interval", lambda row, name, digits=2: "REWORDED")
    out = tmp_path / "reworded"
    build(dataclasses.replace(cfg, out=out, plots=False))
    for name in ("leaderboard.csv", "claims.csv", "made_on.csv"):
        assert (out / name).read_text() == (cfg.runs / name).read_text(), name
    assert "REWORDED" in (out / "leaderboard.md").read_text()
    assert (out / "leaderboard.md").read_text() != (cfg.runs / "leaderboard.md").read_text()


def test_runs_of_another_episode_length_are_not_normalized_against_the_references(board, tmp_path, capsys):
    """The references are returns over EPISODE_STEPS actions: a 5-step run's would read far above the
    planner. Such a task gets no normalized columns and no reference returns; its raw scores stay."""
    reference = board[0].reference
    for seed in range(2):
        write_run(tmp_path, REACH, "dqn", seed, [-3.0, -2.0 - seed / 10], steps_per_episode=5, episodes_per_iteration=30)
    [row] = build(LeaderboardConfig(runs=tmp_path, reference=reference, plots=False, bootstrap_reps=500))
    assert "normalized_score_iqm" not in row and row["planner_return"] == "" and row["final_greedy_return_mean"] == -2.05
    assert f"leaderboard: {REACH}: not normalized, no reference lines: its runs' episodes are 5 steps, the references' 30" \
        in capsys.readouterr().err


def test_a_claim_needs_two_seeds_a_side(board, tmp_path, capsys):
    reference = board[0].reference
    for seed in range(3):
        write_run(tmp_path, REACH, "ddpp", seed, [-10.0, -8.0 + seed / 10])
    write_run(tmp_path, REACH, "dqn", 0, [-10.0, -11.0])
    build(LeaderboardConfig(runs=tmp_path, reference=reference, plots=False, bootstrap_reps=500))
    assert read_csv(tmp_path / "claims.csv") == []  # 3 + 1 seeds: P would be 1.00 [1.00, 1.00] whatever the spread
    assert f"{REACH}: ddpp > dqn not tested on final_greedy_return: 3 and 1 seeds; a claim needs 2 a side" \
        in capsys.readouterr().err
