"""The claims the benchmark tests: the paper's, and the questions a user would ask of the modern
peers. Data, read by the leaderboard (which tests each on every task with runs of both
algorithms) and by the results' verdicts table (which shows them in this order)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Claim:
    """A claim to test: ``better`` beats ``worse`` on each of ``tasks``."""

    better: str
    worse: str
    tasks: tuple[str, ...]
    source: str
    """Who makes it: the paper's figure, or the question it answers."""


# The paper makes its reaching claims for both arm lengths; v0 (the camera view) is history.
REACHING_TASKS = ("PlanarReach6-v1", "PlanarReach15-v1", "PlanarReach6-v0", "PlanarReach15-v0")
PAPER_CLAIMS = (
    Claim("ddpp", "dqn", REACHING_TASKS, "Figs. 5-6"),
    Claim("duel_ddpp", "ddpp", REACHING_TASKS, "Figs. 5-6"),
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
