"""The published archive: its generated tables and the docs' blocks quote the committed CSVs."""

from pathlib import Path

import pytest

from ddpp_bench.evidence.collect import SCORES
from ddpp_bench.io import atomic_write_csv, check_replaceable, read_csv
from ddpp_bench.evidence.diagnosis import DiagnosisConfig, summarize
from ddpp_bench.evidence.results import (BLOCK_BEGIN, BLOCK_END, DOCS, NOT_REPEATED, REPORTED_DIAGNOSIS, REPORTED_RUNS,
                                VERDICT_FOLDERS, checked_elsewhere, cross_machine_checks,
                                generated_blocks, not_repeated, verdicts_markdown, with_blocks_filled)
from ddpp_bench.evidence.verdict_check import record_check

REPO = Path(__file__).resolve().parents[1]


def test_the_verdicts_table_is_what_the_committed_claims_give():
    assert (REPO / "results" / "verdicts.md").read_text() == verdicts_markdown(REPO / "results")


def test_the_reported_runs_diagnosis_is_what_their_metrics_give(tmp_path):
    summarize(DiagnosisConfig(runs=REPO / "results" / REPORTED_RUNS, out=tmp_path / "diagnosis.csv"))
    committed = read_csv(REPO / "results" / REPORTED_DIAGNOSIS)
    assert committed == read_csv(tmp_path / "diagnosis.csv"), "stale: run ddpp-bench results"
    assert {"paper", "planner_demos", "cloth_transfer"} <= {row["experiment"] for row in committed}


@pytest.mark.parametrize("doc", DOCS)
def test_every_generated_block_quotes_its_file_whole(doc):
    blocks = generated_blocks((REPO / doc).read_text())
    assert blocks, f"{doc} has no generated block"
    for name, body in blocks.items():
        assert body == (REPO / name).read_text(), f"{doc}'s block of {name} is stale: run ddpp-bench results"


def test_filling_blocks_replaces_only_the_blocks(tmp_path):
    (tmp_path / "table.md").write_text("| a |\n|---|\n| 1 |\n")
    doc = ("intro\n" + BLOCK_BEGIN.format(name="table.md") + "\nold\n" + BLOCK_END.format(name="table.md")
           + "\noutro\n")
    filled = with_blocks_filled(doc, tmp_path)
    assert filled == ("intro\n" + BLOCK_BEGIN.format(name="table.md") + "\n| a |\n|---|\n| 1 |\n"
                      + BLOCK_END.format(name="table.md") + "\noutro\n")
    assert with_blocks_filled(filled, tmp_path) == filled
    with pytest.raises(SystemExit, match="names missing.md"):
        with_blocks_filled(doc.replace("table.md", "missing.md"), tmp_path)


def test_a_table_is_replaced_only_by_a_superset_of_its_rows(tmp_path):
    path = tmp_path / "t.csv"
    check_replaceable(path, [], ("task",))  # no file yet
    atomic_write_csv(path, [dict(task="a", x=1), dict(task="b", x=2)], ["task", "x"])
    check_replaceable(path, [dict(task="a", x=3), dict(task="b", x=4), dict(task="c", x=5)], ("task",))
    with pytest.raises(SystemExit, match=r"t.csv holds 1 row\(s\) this command did not compute \(the first: task=b\)"):
        check_replaceable(path, [dict(task="a")], ("task",))
    assert read_csv(path) == [dict(task="a", x="1"), dict(task="b", x="2")]


CHECK = dict(task="PlanarReach6-v1", runs="final/paper", claim="ddpp > dqn", seeds="0-9",
             committed_probability_of_improvement=0.91, committed_ci_low=0.74, committed_ci_high=1.0,
             committed_verdict="holds", rerun_probability_of_improvement=0.65, rerun_ci_low=0.39, rerun_ci_high=0.88,
             rerun_verdict="undecided", match=False)
EPYC = [dict(device="AMD EPYC (2 cores)", isa="", commit="abc1234", reruns=20)]


def test_a_verdict_names_the_cross_machine_checks_of_all_its_seeds(tmp_path):
    def checks(task="PlanarReach6-v1", seeds=(10, 10)):
        return cross_machine_checks("final/paper", task, "ddpp > dqn", seeds, tmp_path)

    assert checks() == {} and checked_elsewhere(checks()) is None and not_repeated(checks()) == frozenset()  # no file
    record_check(tmp_path, [dict(CHECK, score="last3_greedy_return"),
                            dict(CHECK, score="final_greedy_return", rerun_verdict="holds", match=True)], EPYC)
    # a subset's check speaks of its 3 + 3 seeds; another folder's of its own runs
    record_check(tmp_path, [dict(CHECK, seeds="2-4", score="final_greedy_return")], EPYC)
    record_check(tmp_path, [dict(CHECK, runs="final/cloth_transfer", score="final_greedy_return")], EPYC)
    assert checked_elsewhere(checks()) == "rerun on AMD EPYC (2 cores) at abc1234: last-3 mean holds → undecided"
    assert not_repeated(checks()) == {"last3_greedy_return"}
    assert checked_elsewhere(checks(seeds=(3, 3))) == "rerun on AMD EPYC (2 cores) at abc1234: final holds → undecided"
    assert checks(task="PlanarReach15-v1") == {}
    # the same claim checked again by the same machines and code replaces its own check
    record_check(tmp_path, [dict(CHECK, score="final_greedy_return", rerun_verdict="holds", match=True)], EPYC)
    assert checked_elsewhere(checks()) == "rerun on AMD EPYC (2 cores) at abc1234: same verdicts"
    assert not_repeated(checks()) == frozenset()
    # reruns trained on two machines, at two commits, are one check named by both
    two = [dict(device="Intel Xeon (2 cores)", isa="AVX512", commit="abc1234", reruns=12),
           dict(device="AMD EPYC (2 cores)", isa="AVX2", commit="def5678", reruns=8)]
    record_check(tmp_path, [dict(CHECK, score="final_greedy_return")], two)
    assert checked_elsewhere(checks()) == ("rerun on AMD EPYC (2 cores) at abc1234: same verdicts; rerun on Intel Xeon "
                                           "(2 cores), AVX512; AMD EPYC (2 cores), AVX2 at abc1234 and def5678: "
                                           "final holds → undecided")
    assert not_repeated(checks()) == {"final_greedy_return"}


MADE_ON = [dict(task="PlanarReach6-v1", algo="ddpp", device="AMD EPYC (2 cores)", isa="AVX2", commit="cca8636", runs=1),
           dict(task="PlanarReach6-v1", algo="ddpp", device="Intel(R) Xeon(R) Processor (2 cores)", isa="",
                commit="ba0c956", runs=1),
           dict(task="PlanarReach6-v1", algo="dqn", device="Intel(R) Xeon(R) Processor (2 cores)", isa="",
                commit="2a3fc32", runs=2)]


def _claims(tmp_path, claims_row):
    for folder, _ in VERDICT_FOLDERS:
        rows = [dict(claims_row, score=score) for score in SCORES] if folder == "final/paper" else []
        atomic_write_csv(tmp_path / folder / "claims.csv", rows, list(claims_row) + ["score"])
        atomic_write_csv(tmp_path / folder / "made_on.csv", MADE_ON if folder == "final/paper" else [], list(MADE_ON[0]))


def test_a_decided_verdict_stands_only_where_every_machine_gives_it(tmp_path):
    claims_row = dict(claim="ddpp > dqn", task="PlanarReach6-v1", protocol="paper", seeds_better=2, seeds_worse=2,
                      probability_of_improvement=1.0, ci_low=1.0, ci_high=1.0, p_value=0.0, verdict="holds",
                      verdict_holm="holds", source="Figs. 5-6", bootstrap_draws=50000)
    _claims(tmp_path, claims_row)
    [row] = [line for line in verdicts_markdown(tmp_path).splitlines() if line.startswith("| DDPP > DQN")]
    assert "| **holds** | **holds** | tuned on this instance; not yet rerun on another machine |" in row
    assert row.endswith("| DDPP: 1 EPYC AVX2 cca8636, 1 Xeon ba0c956; DQN: 2 Xeon 2a3fc32 |")
    assert verdicts_markdown(tmp_path).startswith("P(A > B) over seeds with its 95% interval from 50,000 bootstrap draws")
    check = dict(CHECK, seeds="0-1", committed_probability_of_improvement=1.0, committed_ci_low=1.0)
    record_check(tmp_path, [dict(check, score="final_greedy_return"),
                            dict(check, score="last3_greedy_return", match=True, rerun_verdict="holds")], EPYC)
    [row] = [line for line in verdicts_markdown(tmp_path).splitlines() if line.startswith("| DDPP > DQN")]
    moved = f"final: {NOT_REPEATED}; last-3 mean: holds; greedy AUC: holds; training AUC: holds"
    assert f"| {moved} | {moved} | tuned on this instance; rerun on AMD EPYC (2 cores) at abc1234: final holds → undecided |" in row
    # an undecided verdict stays undecided whatever a rerun gives
    _claims(tmp_path, dict(claims_row, ci_low=0.2, verdict="undecided", verdict_holm="undecided"))
    [row] = [line for line in verdicts_markdown(tmp_path).splitlines() if line.startswith("| DDPP > DQN")]
    assert "| undecided | undecided |" in row
    # with no check, an undecided verdict has nothing a rerun could move
    (tmp_path / "verdict_check.csv").unlink()
    [row] = [line for line in verdicts_markdown(tmp_path).splitlines() if line.startswith("| DDPP > DQN")]
    assert "| undecided | undecided | tuned on this instance |" in row


def test_the_paper_claims_table_is_what_the_committed_claims_give():
    from ddpp_bench.evidence.results import PAPER_CLAIMS_FILE, paper_claims_markdown

    assert (REPO / "results" / PAPER_CLAIMS_FILE).read_text() == paper_claims_markdown(REPO / "results")


def test_the_paper_claims_table_says_which_reading_reproduces_the_paper(tmp_path):
    from ddpp_bench.evidence.claims import PAPER_CLAIMS
    from ddpp_bench.evidence.results import PAPER_CLAIM_COLUMNS, paper_claims_markdown

    def row(claim, task, score, low):
        return dict(claim=f"{claim.better} > {claim.worse}", task=task, score=score, seeds_better=10, seeds_worse=10,
                    probability_of_improvement=max(low, 0.5), ci_low=low, ci_high=1.0,
                    verdict="holds" if low > 0.5 else "undecided")

    by_folder = {}
    for folder, task in PAPER_CLAIM_COLUMNS:
        for claim in PAPER_CLAIMS:
            if task in claim.tasks:
                low = 0.2 if folder == "final/paper" and claim.better == "duel_ddpp" else 0.7
                by_folder.setdefault(folder, []).extend(row(claim, task, score, low) for score in claim.scores or SCORES)
    for folder, rows in by_folder.items():
        atomic_write_csv(tmp_path / folder / "claims.csv", rows, list(rows[0]))
    table = paper_claims_markdown(tmp_path)
    lines = table.splitlines()
    assert lines[0].startswith("| paper claim") and len([l for l in lines if l.startswith("| ")]) == 1 + 6
    assert "| Duel DDPP > DQN | undecided 0.50 [0.20, 1.00] | undecided 0.50 [0.20, 1.00] | holds 0.70 [0.70, 1.00] |" in table
    assert "| DDPP > DQN, more stable (largest greedy drop) | holds 0.70 [0.70, 1.00] |" in table
    assert ("as a distance, 6 of 12; as printed, 12 of 12. The reading as printed reproduces every reaching claim "
            "of the paper; the other does not.") in table
    assert "FlipCloth-v0: not yet run." in table
    # a column not yet run says so and reproduces nothing
    (tmp_path / "final/printed_reward/claims.csv").write_text((tmp_path / "final/printed_reward/claims.csv").read_text()
                                                              .replace("PlanarReach15Printed-v1", "other"))
    table = paper_claims_markdown(tmp_path)
    assert "| not yet run |" in table
    assert "as printed, 6 of 6 tested (of 12). Which reading reproduces the paper is open until both have run." in table


def test_the_paper_figures_plot_the_runs_mean_and_std_over_seeds():
    import statistics

    from ddpp_bench.evidence.paper_figures import FIGURES, figure_path, read_curves
    from ddpp_bench.run_record import read_metrics

    curves = read_curves(REPO / "results")
    for n_links, panels in FIGURES.items():
        if any(r["task"] == task for _, task in panels for r in curves):
            assert figure_path(REPO / "results", n_links).is_file()
    folder, task = FIGURES[6][1]
    point = next(r for r in curves if (r["task"], r["algo"], r["iteration"]) == (task, "duel_ddpp", 7))
    seeds = sorted((REPO / "results" / folder / task / "duel_ddpp").glob("seed_*"))
    returns = [float(read_metrics(seed / "metrics.csv")[6]["train_return_mean"]) for seed in seeds]
    assert point["seeds"] == len(seeds) == 10
    assert point["train_return_mean"] == pytest.approx(statistics.mean(returns), abs=1e-6)
    assert point["train_return_std"] == pytest.approx(statistics.pstdev(returns), abs=1e-6)


def test_rewording_the_verdict_table_changes_no_fact_it_reads(tmp_path, monkeypatch):
    """What the verdict table reads (the checks' verdicts and matches, the claims' scores) comes
    from typed columns, not from the words it renders: reword them all and every read value stays."""
    from ddpp_bench.evidence import results

    claims_row = dict(claim="ddpp > dqn", task="PlanarReach6-v1", protocol="paper", seeds_better=2, seeds_worse=2,
                      probability_of_improvement=1.0, ci_low=1.0, ci_high=1.0, p_value=0.0, verdict="holds",
                      verdict_holm="holds", source="Figs. 5-6", bootstrap_draws=50000)
    _claims(tmp_path, claims_row)
    record_check(tmp_path, [dict(CHECK, seeds="0-1", score="final_greedy_return")],
                 [dict(EPYC[0], isa="AVX512")])

    def facts():
        checks = cross_machine_checks("final/paper", "PlanarReach6-v1", "ddpp > dqn", (2, 2), tmp_path)
        return checks, not_repeated(checks), read_csv(tmp_path / "final/paper/claims.csv")

    before, table = facts(), verdicts_markdown(tmp_path)
    monkeypatch.setattr(results, "NOT_REPEATED", "REWORDED")
    monkeypatch.setattr(results, "SCORE_LABELS", {k: "REWORDED" for k in results.SCORE_LABELS})
    monkeypatch.setattr(results, "ALGO_LABELS", {k: "REWORDED" for k in results.ALGO_LABELS})
    monkeypatch.setattr(results, "short_machine", lambda device, isa: "REWORDED")
    assert facts() == before and verdicts_markdown(tmp_path) != table
    assert "REWORDED" in verdicts_markdown(tmp_path)


@pytest.mark.slow
def test_regenerating_the_archive_loads_no_simulator_and_repeats_it_byte_for_byte(tmp_path):
    """``ddpp-bench results`` on a copy of results/: every table, the diagnosis and the generated
    Markdown come out as committed, and the process never imports torch, optuna or the simulator."""
    import shutil
    import subprocess
    import sys

    copy = tmp_path / "results"
    shutil.copytree(REPO / "results", copy, ignore=shutil.ignore_patterns("*.png", "*.db", "*.pt"))
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "ddpp_bench.evidence.results", "--root", str(copy),
                          "--docs-root", "None", "--no-plots"], capture_output=True, text=True, cwd=REPO, check=True)
    imported = {line.rpartition("|")[2].strip() for line in out.stderr.splitlines()}
    assert "ddpp_bench.evidence.leaderboard" in imported
    assert not imported & {"torch", "optuna", "mani_skill", "sapien", "gymnasium"}
    for path in sorted(copy.rglob("*")):
        if path.is_file() and path.suffix in (".csv", ".md"):
            assert path.read_text() == (REPO / "results" / path.relative_to(copy)).read_text(), path
