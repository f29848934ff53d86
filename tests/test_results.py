"""The published archive: its generated tables and the docs' blocks quote the committed CSVs."""

from pathlib import Path

import pytest

from ddpp_bench.io import atomic_write_csv, check_replaceable, read_csv
from ddpp_bench.diagnosis import DiagnosisConfig, summarize
from ddpp_bench.results import (BLOCK_BEGIN, BLOCK_END, DOCS, REPORTED_DIAGNOSIS, REPORTED_RUNS, checked_elsewhere,
                                generated_blocks, verdicts_markdown, with_blocks_filled)

REPO = Path(__file__).resolve().parents[1]


def test_the_verdicts_table_is_what_the_committed_claims_give():
    assert (REPO / "results" / "verdicts.md").read_text() == verdicts_markdown(REPO / "results")


def test_the_reported_runs_diagnosis_is_what_their_metrics_give(tmp_path):
    summarize(DiagnosisConfig(runs=REPO / "results" / REPORTED_RUNS, out=tmp_path / "diagnosis.csv"))
    committed = read_csv(REPO / "results" / REPORTED_DIAGNOSIS)
    assert committed == read_csv(tmp_path / "diagnosis.csv"), "stale: run python -m ddpp_bench.results"
    assert {"paper", "planner_demos", "cloth_transfer"} <= {row["experiment"] for row in committed}


@pytest.mark.parametrize("doc", DOCS)
def test_every_generated_block_quotes_its_file_whole(doc):
    blocks = generated_blocks((REPO / doc).read_text())
    assert blocks, f"{doc} has no generated block"
    for name, body in blocks.items():
        assert body == (REPO / name).read_text(), f"{doc}'s block of {name} is stale: run python -m ddpp_bench.results"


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


def test_a_verdict_names_the_cross_machine_checks_of_all_its_seeds(tmp_path):
    row = dict(task="PlanarReach6-v1", runs="final/paper", claim="ddpp > dqn", seeds="0-9", committed="0.91 [0.74, 1.00]",
               committed_verdict="holds", rerun="0.65 [0.39, 0.88]", rerun_verdict="undecided at 10+10 seeds",
               match="False", cpu="AMD EPYC (2 cores)", commit="abc1234")
    rows = [dict(row, score="last3_greedy_return"),
            dict(row, score="final_greedy_return", rerun_verdict="holds", match="True"),
            dict(row, seeds="2-4", score="final_greedy_return"),  # a subset's check speaks of its 3 + 3 seeds
            dict(row, runs="final/cloth_transfer", score="final_greedy_return")]
    assert checked_elsewhere("final/paper", "PlanarReach6-v1", "ddpp > dqn", "10+10", tmp_path) is None  # no file
    atomic_write_csv(tmp_path / "verdict_check.csv", rows, list(rows[0]))
    assert checked_elsewhere("final/paper", "PlanarReach6-v1", "ddpp > dqn", "10+10", tmp_path) == (
        "rerun on AMD EPYC (2 cores) at abc1234: last-3 mean holds → undecided")
    assert checked_elsewhere("final/paper", "PlanarReach6-v1", "ddpp > dqn", "3+3", tmp_path) == (
        "rerun on AMD EPYC (2 cores) at abc1234: final holds → undecided")
    assert checked_elsewhere("final/paper", "PlanarReach15-v1", "ddpp > dqn", "10+10", tmp_path) is None
    atomic_write_csv(tmp_path / "verdict_check.csv", rows[1:2], list(rows[0]))
    assert checked_elsewhere("final/paper", "PlanarReach6-v1", "ddpp > dqn", "10+10", tmp_path) == (
        "rerun on AMD EPYC (2 cores) at abc1234: same verdicts")
