"""Does a published verdict survive a rerun on this machine? Retrain a small fixed subset of its
runs here and compare the verdict those seeds give with the one the committed runs give.

``ddpp-bench verdict-check``   the fixed subset (FIXED_SUBSET: a reaching and a cloth claim)
``ddpp-bench verdict-check --runs results/final/paper --task PlanarReach6-v1 --better ddpp --worse dqn --seeds 2-4``

Each seed of both algorithms is trained again from its config.json (``ddpp_bench.evidence.rerun``:
resumable, so a killed check continues), then, for every score of the leaderboard, the
probability of improvement P(better > worse) over those seeds and its interval are computed
from the committed runs and from the reruns, with the same bootstrap. A row per score says
whether the two verdicts (holds, refuted, undecided) match, and which machines and commits
trained the reruns (their records' starts); the rows go to ``<out-root>/verdict_check.csv``.
Bit-identical reruns need the same commit, CPU instruction set and torch build
(docs/reproducing.md); what this check asks is whether the conclusion survives when they differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from ddpp_bench.agents import AlgoName
from ddpp_bench.io import atomic_write_csv, commit_label, read_csv
from ddpp_bench.evidence.leaderboard import SCORES, seed_scores, verdict
from ddpp_bench.evidence.rerun import RerunConfig, rerun
from ddpp_bench.run_record import InvalidRun, checked_run, machine_label, read_run_record
from ddpp_bench.evidence.stats import check_bootstrap_seed, check_draws, improvement_interval
from ddpp_bench.config import parse_seeds
from ddpp_bench.choices import TaskId
from ddpp_bench.evidence.stages import STAGES
from ddpp_bench.cli import command

FIELDS = ["task", "runs", "claim", "seeds", "score", "committed", "committed_verdict", "rerun", "rerun_verdict", "match",
          "cpu", "commit"]


@dataclass(frozen=True)
class CheckedClaim:
    task: TaskId
    better: AlgoName
    worse: AlgoName
    seeds: str


# the paper's first reaching claim and its cloth claim (Fig. 9), on 3 seeds of each algorithm
# of their stages under the paper's protocol (the runs folder's default)
FIXED_SUBSET = (CheckedClaim(STAGES["reach6_paper"].task, "ddpp", "dqn", "2-4"),
                CheckedClaim(STAGES["cloth"].task, "duel_ddpp", "duel_dqn", "0-2"))


@dataclass
class VerdictCheckConfig:
    runs: Path = Path("results/final/paper")
    """The published runs folder (<runs>/<task>/<algo>/seed_<k>/)."""
    task: TaskId | None = None
    """The claim's task. A claim is named whole (task, better, worse, seeds) or not at all: then
    every claim of the fixed subset is checked."""
    better: AlgoName | None = None
    """The claim's better algorithm."""
    worse: AlgoName | None = None
    seeds: str | None = None
    """The seeds of both algorithms to retrain, a range '2-4' or a list '0,5,7'."""
    out_root: Path = Path("runs/verdict_check")
    """Where the reruns and verdict_check.csv go."""
    bootstrap_reps: int = 50_000
    """Bootstrap draws per interval (the leaderboard's)."""
    bootstrap_seed: int = 0

    def __post_init__(self):
        if self.seeds is not None:
            parse_seeds(self.seeds)
        if self.better is not None and self.better == self.worse:
            raise ValueError(f"--better and --worse are both {self.better}: a claim compares two algorithms")
        check_draws("bootstrap_reps", self.bootstrap_reps)
        check_bootstrap_seed(self.bootstrap_seed)

    def claims(self) -> tuple[CheckedClaim, ...]:
        named = dict(task=self.task, better=self.better, worse=self.worse, seeds=self.seeds)
        if all(value is None for value in named.values()):
            return FIXED_SUBSET
        missing = [f"--{key}" for key, value in named.items() if value is None]
        if missing:
            raise SystemExit(f"name the claim whole or not at all (then the fixed subset is checked): "
                             f"{', '.join(missing)} missing")
        return (CheckedClaim(**named),)


def published_folder(runs: Path) -> str:
    """The runs folder as the verdict tables name it: relative to the archive (a folder named
    ``results``) that holds it, e.g. ``final/paper``; a folder outside any archive, as given."""
    parts = runs.resolve().parts
    if "results" not in parts:
        return str(runs)
    return "/".join(parts[len(parts) - parts[::-1].index("results"):])


def _committed_runs(runs: Path, claim: CheckedClaim) -> dict[str, list[Path]]:
    return {algo: [runs / claim.task / algo / f"seed_{s}" for s in parse_seeds(claim.seeds)]
            for algo in (claim.better, claim.worse)}


def _require_finished(dirs: list[Path]) -> None:
    """Every run checked (checked_run) and finished, or one line naming each that is not."""
    problems = []
    for d in dirs:
        try:
            if not checked_run(d).finished:
                problems.append(f"{d} (unfinished)")
        except InvalidRun as err:
            problems.append(str(err))
    if problems:
        raise SystemExit(f"no finished run in: {'; '.join(problems)}")


def trained_by(dirs: list[Path]) -> tuple[str, str]:
    """The machines and the code that trained runs, from every start their config.json records,
    in the order they started: a rerun finished by an earlier check, or resumed at another
    commit, is named by what trained it, not by the checkout that compares it."""
    starts = sorted((start for d in dirs for start in read_run_record(d)["starts"]),
                    key=lambda start: start["time"])
    machines = dict.fromkeys(machine_label(s["machine"]) for s in starts)
    commits = dict.fromkeys(commit_label(s) for s in starts)
    return "; ".join(machines), " and ".join(commits)


def _scores(dirs: list[Path]) -> dict:
    return seed_scores([{"rows": checked_run(d).rows} for d in dirs])


def _estimate(better: dict, worse: dict, score: str, cfg: VerdictCheckConfig) -> tuple[str, str]:
    p, low, high, _ = improvement_interval(better[score], worse[score], cfg.bootstrap_reps, cfg.bootstrap_seed)
    return f"{p:.2f} [{low:.2f}, {high:.2f}]", verdict(low, high)


def check_claim(cfg: VerdictCheckConfig, claim: CheckedClaim) -> list[dict]:
    """Retrain one claim's seeds here (their committed runs finished: check() makes sure of it
    first); a row per score, also written to <out-root>/verdict_check.csv."""
    out = cfg.out_root / "verdict_check.csv"
    name = f"{claim.better} > {claim.worse}"
    keys = [dict(task=claim.task, runs=published_folder(cfg.runs), claim=name, seeds=claim.seeds, score=score)
            for score in SCORES]
    committed = _committed_runs(cfg.runs, claim)
    again = {algo: [d for d, _ in rerun(RerunConfig(runs=tuple(dirs), out_root=cfg.out_root))]
             for algo, dirs in committed.items()}
    before = {algo: _scores(dirs) for algo, dirs in committed.items()}
    after = {algo: _scores(dirs) for algo, dirs in again.items()}
    cpu, commit = trained_by([d for dirs in again.values() for d in dirs])
    rows = []
    for key in keys:
        score = key["score"]
        old, old_verdict = _estimate(before[claim.better], before[claim.worse], score, cfg)
        new, new_verdict = _estimate(after[claim.better], after[claim.worse], score, cfg)
        rows.append(key | dict(committed=old, committed_verdict=old_verdict, rerun=new, rerun_verdict=new_verdict,
                               match=old_verdict == new_verdict, cpu=cpu, commit=commit))
        print(f"{claim.task} {name} on seeds {claim.seeds}, {score}: committed {old} {old_verdict}; "
              f"rerun here {new} {new_verdict}: {'same verdict' if rows[-1]['match'] else 'VERDICT CHANGES'}")
    # the file keeps the other checks' rows: a check replaces its own only
    kept = [r for r in (read_csv(out) if out.exists() else [])
            if tuple(r.get(k) for k in keys[0]) not in {tuple(k.values()) for k in keys}]
    atomic_write_csv(out, kept + rows, FIELDS)
    print(f"wrote {out}")
    return rows


def check(cfg: VerdictCheckConfig) -> list[dict]:
    """Check every claim of the configuration (cfg.claims()), one after another."""
    claims = cfg.claims()
    _require_finished([d for claim in claims for dirs in _committed_runs(cfg.runs, claim).values() for d in dirs])
    return [row for claim in claims for row in check_claim(cfg, claim)]


@command
def main() -> None:
    check(tyro.cli(VerdictCheckConfig))


if __name__ == "__main__":
    main()
