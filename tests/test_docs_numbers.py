"""Numbers in the docs' prose that no generated block holds, checked against the committed CSVs:
each test renders a sentence's figures from the runs and finds that text in the page, so a figure
that the runs no longer give (or never gave) fails here instead of going stale."""

from pathlib import Path

from ddpp_bench.evidence import stats
from ddpp_bench.evidence.diagnosis import NEVER_MOVE_TOLERANCE
from ddpp_bench.io import read_csv
from ddpp_bench.reference_table import load_reference
from ddpp_bench.run_record import read_metrics

REPO = Path(__file__).resolve().parents[1]
RESULTS_PAGE = (REPO / "docs" / "results.md").read_text()
FINAL = REPO / "results" / "final"
NUMBER_WORDS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five"}


def _num(value: float) -> str:
    return f"{value:.2f}".replace("-", "−")


def final_returns(folder: str, task: str, algo: str) -> list[float]:
    """Each seed's final greedy return, in seed order."""
    seeds = sorted((FINAL / folder / task / algo).glob("seed_*"), key=lambda p: int(p.name.split("_")[1]))
    return [float(read_metrics(seed / "metrics.csv")[-1]["greedy_return"]) for seed in seeds]


def _row(folder: str, task: str, algo: str) -> dict:
    return next(r for r in read_csv(FINAL / folder / "leaderboard.csv") if (r["task"], r["algo"]) == (task, algo))


def test_the_ddpp_seeds_above_never_move_on_planarreach6_under_paper():
    never_move = load_reference()[("PlanarReach6-v1", "never_move")]
    above = sorted(r for r in final_returns("paper", "PlanarReach6-v1", "ddpp") if r > never_move + NEVER_MOVE_TOLERANCE)
    values = ", ".join(_num(r) for r in above[:-1]) + f" and {_num(above[-1])}"
    assert f"({NUMBER_WORDS[len(above)]} of DDPP's above it, at {values})" in RESULTS_PAGE


def test_drq_on_the_cloth_with_its_reaching_settings_seed_by_seed():
    normalize = stats.normalizer("FlipCloth-v0", load_reference())
    finals = [_num(normalize(r)) for r in final_returns("cloth_transfer", "FlipCloth-v0", "drq")]
    text = f"its {NUMBER_WORDS[len(finals)]} seeds end at {', '.join(finals[:-1])} and {finals[-1]} of the planner"
    assert text in RESULTS_PAGE
    assert max(float(f) for f in finals) < 0.5  # "does not learn the cloth"


def test_bootstrapped_ddpp_rnd_on_planarreach15_and_what_lies_below_it():
    rows = {r["algo"]: r for r in read_csv(FINAL / "paper" / "leaderboard.csv") if r["task"] == "PlanarReach15-v1"}
    rnd = rows["bootstrapped_ddpp_rnd"]
    below = [algo for algo, r in rows.items() if float(r["normalized_score_iqm"]) < float(rnd["normalized_score_iqm"])]
    assert below == ["bootstrapped_ddpp"]
    never_move = stats.normalizer("PlanarReach15-v1", load_reference())(float(rnd["never_move_return"]))
    text = (f"normalized IQM is {_num(float(rnd['normalized_score_iqm']))} [{_num(float(rnd['normalized_score_iqm_ci_low']))}, "
            f"{_num(float(rnd['normalized_score_iqm_ci_high']))}], above only bootstrapped DDPP's\n"
            f"{_num(float(rows['bootstrapped_ddpp']['normalized_score_iqm']))} and below never-move's {_num(never_move)}.")
    assert text in RESULTS_PAGE


def test_the_machines_named_for_the_final_runs_are_the_ones_that_made_them():
    families = {" ".join(w for w in row["device"].replace("(R)", "").split() if w in ("Intel", "Xeon", "AMD", "EPYC"))
                for path in FINAL.glob("*/made_on.csv") for row in read_csv(path)}
    assert families == {"Intel Xeon", "AMD EPYC"}
    assert "shared 2-core machines without a GPU, an Intel Xeon and AMD EPYCs" in RESULTS_PAGE


def _check_row(task: str, claim: str, seeds: str, commit: str, score: str) -> dict:
    """A cross-machine check's row of a score, the check named by what it retrained and at which commit."""
    at = {row["check"] for row in read_csv(REPO / "results" / "verdict_check_made_on.csv") if row["commit"] == commit}
    [row] = [r for r in read_csv(REPO / "results" / "verdict_check.csv") if r["check"] in at
             and (r["task"], r["claim"], r["seeds"], r["score"]) == (task, claim, seeds, score)]
    return row


def test_the_cross_machine_checks_figures_are_their_rows():
    """The reaching checks' paragraph quotes verdict_check.csv: each P(A > B) [interval] it gives
    (or P alone, where it gives only the move) is a check's row, from the committed runs or the reruns."""
    page = " ".join(RESULTS_PAGE.split())
    quoted = [("ddpp > dqn", "2-4", "f475864", "auc_train_return", ("committed", "rerun")),
              ("ddpp > dqn", "0-9", "920adfe", "final_greedy_return", ("committed", "rerun")),
              ("ddpp > dqn", "0-9", "920adfe", "last3_greedy_return", ("committed", "rerun")),
              ("ddpp > dqn", "0-9", "464d61b", "final_greedy_return", ("rerun",)),
              ("ddpp > dqn", "0-9", "464d61b", "last3_greedy_return", ("rerun",)),
              ("ddpp > dqn", "2-4", "464d61b", "final_greedy_return", ("committed", "rerun")),
              ("duel_ddpp > ddpp", "0-9", "464d61b", "final_greedy_return", ("committed", "rerun")),
              ("duel_ddpp > ddpp", "0-9", "464d61b", "last3_greedy_return", ("rerun",)),
              ("drq > duel_ddpp", "0-9", "464d61b", "final_greedy_return", ("committed", "rerun"))]
    for claim, seeds, commit, score, sides in quoted:
        row = _check_row("PlanarReach6-v1", claim, seeds, commit, score)
        for side in sides:
            p, low, high = (_num(float(row[f"{side}_{field}"])) for field in ("probability_of_improvement", "ci_low",
                                                                                "ci_high"))
            text = f"{p} [{low}, {high}]"
            assert text in page, (claim, seeds, commit, score, side, text)
    auc = _check_row("PlanarReach6-v1", "drq > ddpp", "0-9", "464d61b", "auc_train_return")
    assert (auc["committed_verdict"], auc["rerun_verdict"]) == ("refuted", "refuted")
    moved = f"{_num(float(auc['committed_probability_of_improvement']))} → {_num(float(auc['rerun_probability_of_improvement']))}"
    assert f"DrQ(ε) > DDPP keeps every verdict (training AUC refuted, {moved})" in page
