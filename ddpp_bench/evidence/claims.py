"""The claims the benchmark tests: the paper's, and the questions a user would ask of the modern
peers. Data, read by the leaderboard (which tests each on every task with runs of both
algorithms) and by the results' verdicts table (which shows them in this order)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal



# "Stably improved" (the paper's reaching claim), as a per-seed score (collect.seed_scores): minus
# the largest drop of the greedy return from one iteration to the next (0: it never fell; higher
# is more stable). It says nothing of how high a run got, so it is read beside the others.
STABILITY = "greedy_stability"
# A claim's verdict as claims.csv and verdict_check.csv store it (leaderboard.verdict): words
# for people ("undecided at 10+10 seeds") are rendered from it and the seed counts, never stored.
Verdict = Literal["holds", "refuted", "undecided"]
# The cross-machine checks (verdict_check): a check retrains a claim's seeds (CHECK_CLAIM) on some
# machine; the same claim may be checked on several. verdict_check.csv holds a row per check and
# score: P(better > worse) with its interval and verdict from the committed runs and from the
# reruns (CHECK_FIELDS); verdict_check_made_on.csv a row per check and (device, instruction set,
# commit) that trained its reruns, with how many of them had a start there (CHECK_MADE_ON_FIELDS).
# ``check`` numbers the checks; a check of one claim by the same machines and code replaces its own.
CHECK_CLAIM = ["task", "runs", "claim", "seeds"]
CHECK_FIELDS = ["check"] + CHECK_CLAIM + ["score"] + [f"{side}_{field}" for side in ("committed", "rerun")
                                                      for field in ("probability_of_improvement", "ci_low", "ci_high",
                                                                    "verdict")] + ["match"]
CHECK_MADE_ON_FIELDS = ["check", "device", "isa", "commit", "reruns"]


@dataclass(frozen=True)
class Claim:
    """A claim to test: ``better`` beats ``worse`` on each of ``tasks``, by each of ``scores``."""

    better: str
    worse: str
    tasks: tuple[str, ...]
    source: str
    """Who makes it: the paper's figure, or the question it answers."""
    scores: tuple[str, ...] | None = None
    """The per-seed scores (collect.seed_scores) it is tested on, higher better on each; None:
    the leaderboard's (collect.SCORES)."""

    @property
    def name(self) -> str:
        """The claim as claims.csv and verdict_check.csv key it: ``claim_name(better, worse)``."""
        return claim_name(self.better, self.worse)


def claim_name(better: str, worse: str) -> str:
    """A claim's key in the tables, "ddpp > dqn": an identifier, never read back for its parts."""
    return f"{better} > {worse}"


# The paper makes its reaching claims for both arm lengths, under its reward as the distance
# (v1) and as printed (Printed-v1); v0 (the camera view) is history.
REACHING_TASKS = ("PlanarReach6-v1", "PlanarReach15-v1", "PlanarReach6Printed-v1", "PlanarReach15Printed-v1",
                  "PlanarReach6-v0", "PlanarReach15-v0")
# Sec. IV-A: "both DDPP and Duel DDPP ... stably improved their performance with only around 2000
# samples (14 iterations) while DQN and Duel DQN could not", and Duel DDPP "outperformed DDPP in
# all simulations"; Fig. 9: Duel DDPP above Duel DQN on the cloth.
PAPER_CLAIMS = (
    *(Claim(better, worse, REACHING_TASKS, "Figs. 5-6") for better in ("ddpp", "duel_ddpp") for worse in ("dqn", "duel_dqn")),
    Claim("duel_ddpp", "ddpp", REACHING_TASKS, "Figs. 5-6"),
    Claim("ddpp", "dqn", REACHING_TASKS, "Figs. 5-6, stably", scores=(STABILITY,)),
    Claim("duel_ddpp", "duel_dqn", ("FlipCloth-v0",), "Fig. 9"),
)
# Where DrQ(eps), what a user would pick today, stands against the paper's agents and M-DQN, and
# whether Duel DDPP gains from the same augmented minibatches (its update rule or the features?).
EVERY_TASK = REACHING_TASKS + ("FlipCloth-v0",)
PEER_QUESTIONS = (
    *(Claim("drq", rival, EVERY_TASK, "modern peer") for rival in ("ddpp", "duel_ddpp", "mdqn")),
    Claim("duel_ddpp_aug", "duel_ddpp", EVERY_TASK, "augmentation"),
)
# Deep exploration (beyond the paper): does committing to one ensemble head per episode find
# what dithering does not, and does RND's novelty bonus add to it?
EXPLORATION_QUESTIONS = (
    Claim("bootstrapped_ddpp", "ddpp", EVERY_TASK, "deep exploration"),
    Claim("bootstrapped_ddpp", "duel_dqn", EVERY_TASK, "deep exploration"),
    Claim("bootstrapped_ddpp_rnd", "bootstrapped_ddpp", EVERY_TASK, "novelty bonus"),
    Claim("bootstrapped_dqn_rnd", "bootstrapped_dqn", EVERY_TASK, "novelty bonus"),
)
CLAIMS = PAPER_CLAIMS + PEER_QUESTIONS + EXPLORATION_QUESTIONS
