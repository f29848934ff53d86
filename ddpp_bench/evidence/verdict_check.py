"""Does a published verdict survive a rerun on this machine? Retrain a small fixed subset of its
runs here and compare the verdict those seeds give with the one the committed runs give.

``ddpp-bench verdict-check``   the fixed subset (FIXED_SUBSET: a reaching and a cloth claim)
``ddpp-bench verdict-check --runs results/final/paper --task PlanarReach6-v1 --better ddpp --worse dqn --seeds 2-4``

Each seed of both algorithms is trained again from its config.json (``ddpp_bench.evidence.rerun``:
resumable, so a killed check continues), then, for every score of the leaderboard, the
probability of improvement P(better > worse) over those seeds and its interval are computed
from the committed runs and from the reruns, with the same bootstrap. A row per score says
whether the two verdicts (holds, refuted, undecided) match; the rows go to
``<out-root>/verdict_check.csv`` (claims.CHECK_FIELDS). Which machines and commits trained the
reruns (their records' starts) go to ``<out-root>/verdict_check_made_on.csv``
(claims.CHECK_MADE_ON_FIELDS): a row per check and (device, instruction set, commit), with how
many of its reruns had a start there.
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
from ddpp_bench.run_record import InvalidRun, checked_run, read_run_record, recorded_device_isa
from ddpp_bench.evidence.stats import check_bootstrap_seed, check_draws, improvement_interval
from ddpp_bench.config import parse_seeds
from ddpp_bench.choices import TaskId
from ddpp_bench.evidence.stages import STAGES
from ddpp_bench.evidence.claims import CHECK_CLAIM, CHECK_FIELDS, CHECK_MADE_ON_FIELDS, claim_name
from ddpp_bench.cli import command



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
    if problems:  # a verdict over fewer seeds would be another claim's
        shown = "; ".join(problems[:5]) + (f"; and {len(problems) - 5} more" if len(problems) > 5 else "")
        raise SystemExit(f"the check needs every run of the claim finished and intact, and {len(problems)} of "
                         f"{len(dirs)} are not: {shown}")


def trained_by(dirs: list[Path]) -> list[dict]:
    """The machines and the code that trained runs, from every start their config.json records:
    a row per (device, isa, commit) in the order they first started, with how many of the runs
    had a start there. A rerun finished by an earlier check, or resumed at another commit, is
    named by what trained it, not by the checkout that compares it."""
    starts = sorted(((start, d) for d in dirs for start in read_run_record(d)["starts"]),
                    key=lambda item: item[0]["time"])
    runs: dict[tuple[str, str, str], set[Path]] = {}
    for start, d in starts:
        runs.setdefault((*recorded_device_isa(start), commit_label(start)), set()).add(d)
    return [dict(device=device, isa=isa, commit=commit, reruns=len(where))
            for (device, isa, commit), where in runs.items()]


def _scores(dirs: list[Path]) -> dict:
    return seed_scores([{"rows": checked_run(d).rows} for d in dirs])


def _estimate(better: dict, worse: dict, score: str, cfg: VerdictCheckConfig, side: str) -> dict:
    p, low, high, _ = improvement_interval(better[score], worse[score], cfg.bootstrap_reps, cfg.bootstrap_seed)
    return {f"{side}_probability_of_improvement": round(p, 4), f"{side}_ci_low": round(low, 4),
            f"{side}_ci_high": round(high, 4), f"{side}_verdict": verdict(low, high)}


def _interval(row: dict, side: str) -> str:
    return (f"{row[f'{side}_probability_of_improvement']:.2f} [{row[f'{side}_ci_low']:.2f}, {row[f'{side}_ci_high']:.2f}] "
            f"{row[f'{side}_verdict']}")


def compare(cfg: VerdictCheckConfig, claim: CheckedClaim, committed: dict[str, list[Path]],
            again: dict[str, list[Path]]) -> tuple[list[dict], list[dict]]:
    """A claim's check from its committed runs and their reruns (each a list per algorithm): a
    verdict_check.csv row per score and the reruns' verdict_check_made_on.csv rows, unnumbered."""
    key = dict(task=claim.task, runs=published_folder(cfg.runs), claim=claim_name(claim.better, claim.worse),
               seeds=claim.seeds)
    before = {algo: _scores(dirs) for algo, dirs in committed.items()}
    after = {algo: _scores(dirs) for algo, dirs in again.items()}
    rows = []
    for score in SCORES:
        row = (key | dict(score=score) | _estimate(before[claim.better], before[claim.worse], score, cfg, "committed")
               | _estimate(after[claim.better], after[claim.worse], score, cfg, "rerun"))
        rows.append(row | dict(match=row["committed_verdict"] == row["rerun_verdict"]))
    return rows, trained_by([d for dirs in again.values() for d in dirs])


def _machines(made_on: list[dict]) -> list[tuple[str, str, str]]:
    return [(row["device"], row["isa"], row["commit"]) for row in made_on]


def record_check(out_root: Path, rows: list[dict], made_on: list[dict]) -> int:
    """Write a check into <out-root>/verdict_check.csv and verdict_check_made_on.csv beside the
    other checks' rows, replacing an earlier check of the same claim by the same machines and
    code; returns its number."""
    checks_path, made_on_path = out_root / "verdict_check.csv", out_root / "verdict_check_made_on.csv"
    checks, machines = read_csv(checks_path, missing_ok=True), read_csv(made_on_path, missing_ok=True)
    claim = [rows[0][k] for k in CHECK_CLAIM]
    same = {row["check"] for row in checks if [row[k] for k in CHECK_CLAIM] == claim
            and _machines([m for m in machines if m["check"] == row["check"]]) == _machines(made_on)}
    number = int(min(same)) if same else 1 + max((int(row["check"]) for row in checks), default=0)
    keep = same | {str(number)}
    atomic_write_csv(made_on_path, [m for m in machines if m["check"] not in keep]
                     + [dict(check=number) | m for m in made_on], CHECK_MADE_ON_FIELDS)
    atomic_write_csv(checks_path, [r for r in checks if r["check"] not in keep]
                     + [dict(check=number) | r for r in rows], CHECK_FIELDS)
    return number


def check_claim(cfg: VerdictCheckConfig, claim: CheckedClaim) -> list[dict]:
    """Retrain one claim's seeds here (their committed runs finished: check() makes sure of it
    first); a row per score, also written to <out-root>/verdict_check.csv, and the reruns'
    machines to <out-root>/verdict_check_made_on.csv."""
    committed = _committed_runs(cfg.runs, claim)
    again = {algo: [d for d, _ in rerun(RerunConfig(runs=tuple(dirs), out_root=cfg.out_root))]
             for algo, dirs in committed.items()}
    rows, made_on = compare(cfg, claim, committed, again)
    for row in rows:
        print(f"{claim.task} {row['claim']} on seeds {claim.seeds}, {row['score']}: committed {_interval(row, 'committed')}; "
              f"rerun here {_interval(row, 'rerun')}: {'same verdict' if row['match'] else 'VERDICT CHANGES'}")
    number = record_check(cfg.out_root, rows, made_on)
    print(f"wrote check {number} to {cfg.out_root / 'verdict_check.csv'} and {cfg.out_root / 'verdict_check_made_on.csv'}")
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
