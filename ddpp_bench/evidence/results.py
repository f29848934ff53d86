"""The published archive, ``results/``, regenerated from its runs in one command.

``ddpp-bench results [--root results] [--no-plots]``

- every folder of ``FOLDERS``: its leaderboard (``leaderboard.csv``, ``claims.csv``,
  ``leaderboard.md``, ``plots/``), as ``ddpp-bench leaderboard --runs <folder>`` writes it;
- ``diagnosis/summary.csv``, as ``ddpp-bench diagnosis`` writes it, and the same
  columns (closest approach, start-state entropy, seeds beating never-move, ...) for the
  reported runs: ``final/diagnosis.csv``, a row per (folder, task, algo);
- ``verdicts.md``: every claim of the reported folders (``VERDICT_FOLDERS``) in one table, with
  the folder's condition named, read from their ``claims.csv``, and the cross-machine checks of
  ``verdict_check.csv``: a decided verdict that a rerun of all its seeds elsewhere did not repeat
  is published as undecided;
- the generated blocks of ``DOCS`` (the README and its docs pages): each quotes a Markdown file
  of ``results/`` whole, between ``BLOCK_BEGIN`` and ``BLOCK_END`` lines naming it.

Nothing is merged by hand: the test suite checks that ``verdicts.md`` is what
:func:`verdicts_markdown` makes of the committed ``claims.csv`` files, and that every generated
block equals the file it names.
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import tyro

from ddpp_bench.evidence import paper_figures
from ddpp_bench.agents import REGISTRY
from ddpp_bench.choices import PRINTED_REWARD_TASKS, TASK_SCHEDULE_DEFAULTS
from ddpp_bench.evidence import stats
from ddpp_bench.evidence.claims import CLAIMS, PAPER_CLAIMS, STABILITY
from ddpp_bench.config import PROTOCOLS, Schedule
from ddpp_bench.evidence.stages import READING_STAGES, STAGES, TUNED_ON
from ddpp_bench.io import atomic_write_text, read_csv
from ddpp_bench.run_record import machine_label, read_run_record, short_machine
from ddpp_bench.config import parse_seeds
from ddpp_bench.cli import command

# (folder under the root, what its runs are) for the verdicts: the tuned agents' reported runs.
VERDICT_FOLDERS = (("final/planner_demos", "`planner_demos`"), ("final/paper", "`paper`"),
                   ("final/cloth_transfer", "reaching settings"),
                   ("final/planner_demos_in_budget", "`planner_demos_in_budget`"),
                   ("final/printed_reward", "`paper`"))
# Every runs folder with a leaderboard: the reported ones, then the v0 history at the root.
FOLDERS = tuple(folder for folder, _ in VERDICT_FOLDERS) + (".",)
# The condition of a folder's runs that ran at the config defaults (experiments.STAGES: untuned).
AT_DEFAULTS = "defaults"
ALGO_LABELS = {name: entry.label for name, entry in REGISTRY.items()}
SCORE_LABELS = {"final_greedy_return": "final", "last3_greedy_return": "last-3 mean", "auc_greedy_return": "greedy AUC",
                "auc_train_return": "training AUC", STABILITY: "stability"}
# A generated block in a doc: the named file of results/, quoted whole between these lines.
BLOCK_BEGIN = "<!-- BEGIN {name}: ddpp-bench results writes this block -->"
BLOCK_END = "<!-- END {name} -->"
BLOCK_PATTERN = re.compile(r"<!-- BEGIN (\S+): ddpp-bench results writes this block -->\n(.*?)<!-- END \1 -->",
                           re.DOTALL)
DOCS = ("README.md", "docs/results.md", "docs/history.md", "docs/benchmarks.md")
# The diagnosis of the reported runs: their folders (protocols) take the place of experiments.
REPORTED_RUNS = "final"
REPORTED_DIAGNOSIS = "final/diagnosis.csv"
PAPER_CLAIMS_FILE = "paper_claims.md"


@dataclass
class ResultsConfig:
    root: Path = Path("results")
    """The archive: runs folders, the diagnosis and verdicts.md."""
    docs_root: Path | None = Path(".")
    """Where DOCS lie, whose generated blocks are rewritten (None: leave them)."""
    plots: bool = True
    bootstrap_reps: int = 50_000
    """Bootstrap draws per interval (the leaderboard's default, which the committed tables use)."""

    def __post_init__(self):
        stats.check_draws("bootstrap_reps", self.bootstrap_reps)
        if self.docs_root is not None and not any((self.docs_root / d).is_file() for d in DOCS):
            raise ValueError(f"--docs-root {self.docs_root} holds none of {', '.join(DOCS)} (the docs whose "
                             "generated blocks are rewritten); name the checkout's root, or --docs-root None")


def _label(claim) -> str:
    """A claim (claims.Claim) in the algorithms' names for people."""
    return f"{ALGO_LABELS.get(claim.better, claim.better)} > {ALGO_LABELS.get(claim.worse, claim.worse)}"


def _interval(row: dict) -> str:
    return f"{float(row['probability_of_improvement']):.2f} [{float(row['ci_low']):.2f}, {float(row['ci_high']):.2f}]"


# The published word for a decided score whose verdict a cross-machine check did not repeat:
# holds or refuted stands only where every machine that trained all of its seeds gives it.
NOT_REPEATED = "undecided (machines differ)"
DECIDED = ("holds", "refuted")
# What a decided verdict rests on while no check has retrained all of its seeds on another machine.
NOT_RERUN = "not yet rerun on another machine"


def _verdict(by_score: dict[str, dict], column: str, not_repeated: frozenset[str] = frozenset()) -> str:
    """One word where every score's verdict in ``column`` agrees (bold when decided), else each
    score's; a decided score in ``not_repeated`` reads NOT_REPEATED."""
    words = {name: row[column] for name, row in by_score.items()}
    words = {name: NOT_REPEATED if name in not_repeated and word in DECIDED else word for name, word in words.items()}
    if len(set(words.values())) == 1:
        word = next(iter(words.values()))
        return f"**{word}**" if word in DECIDED else word
    return "; ".join(f"{SCORE_LABELS[name]}: {word}" for name, word in words.items())


def _made_on(algo: str, made_on: list[dict]) -> str:
    """An algorithm's runs as the verdict table names them, from its rows of the folder's
    made_on.csv: "DQN: 10 Xeon 2a3fc32"."""
    return f"{ALGO_LABELS.get(algo, algo)}: " + (", ".join(
        f"{row['runs']} {short_machine(row['device'], row['isa'])} {row['commit']}" for row in made_on) or "?")


def stages_of(folder: str, task: str) -> list:
    """The stages (experiments.STAGES) whose runs of ``task`` lie in ``folder``."""
    return [stage for stage in STAGES.values() if f"final/{stage.folder}" == folder and stage.task == task]


def untuned(folder: str, task: str) -> bool:
    """``folder``'s runs of ``task`` run the config defaults, no study's settings."""
    return any(stage.tuned_under is None for stage in stages_of(folder, task))


def rests_on(folder: str, task: str, root: Path) -> str:
    """What a verdict row rests on besides the agents' own samples of an instance they were not
    tuned on: the studies' instance (PlanarReach6-v1 is deterministic, with one start state),
    the planner's demonstrations (whose return is the score's 1.0), outside the sample count or
    counted in it, and fewer greedy episodes per evaluation than the task's default (as the runs
    under ``root`` recorded it)."""
    stages = stages_of(folder, task)
    notes = []
    default_episodes = TASK_SCHEDULE_DEFAULTS[task]["eval_episodes"]
    recorded = {read_run_record(path.parent).get("eval_episodes", default_episodes)
                for path in (root / folder / task).glob("*/seed_*/config.json")}
    fewer = sorted(n for n in recorded if n < default_episodes)
    if fewer:
        counts = f"{fewer[0]}" if len(fewer) == 1 else f"{fewer[0]}–{fewer[-1]}"
        notes.append(f"{counts} greedy episodes per evaluation point (the task's default: {default_episodes})")
    if task == TUNED_ON and any(stage.tuned_under is not None for stage in stages):
        notes.append("tuned on this instance")
    if task in PRINTED_REWARD_TASKS and any(stage.tuned_under is not None for stage in stages):
        notes.append("tuned on the other reading")
    demonstrated = [PROTOCOLS[stage.protocol] for stage in stages
                    if PROTOCOLS[stage.protocol].demos.episodes_per_iteration]
    if demonstrated:
        protocol = demonstrated[0]
        # the transitions of one episode per iteration, over the run
        one_per_iteration = Schedule().steps_per_episode * TASK_SCHEDULE_DEFAULTS[task]["iterations"]
        demos = protocol.demos.episodes_per_iteration * one_per_iteration
        if protocol.episodes_per_iteration is None:  # the demonstrations are not in the budget
            notes.append(f"{demos} transitions of the planner (whose return is 1.0) beside the samples")
        else:
            budget = (protocol.episodes_per_iteration + protocol.demos.episodes_per_iteration) * one_per_iteration
            notes.append(f"{demos} of the {budget:,} transitions the planner's (whose return is 1.0)")
    return "; ".join(notes) or "–"


def _seeds(claim_row: dict) -> tuple[int, int]:
    """A claims.csv row's seeds of each side."""
    return int(claim_row["seeds_better"]), int(claim_row["seeds_worse"])


def cross_machine_checks(folder: str, task: str, claim: str, seeds: tuple[int, int], root: Path
                         ) -> dict[tuple[tuple[str, str, str], ...], list[dict]]:
    """The rows of the cross-machine checks (``root``/verdict_check.csv, ``ddpp-bench
    verdict-check``) that retrained all of a verdict's seeds, by the (device, isa, commit) that
    trained each check's reruns (``root``/verdict_check_made_on.csv): a check of a subset speaks
    of fewer seeds than the verdict's."""
    trained: dict[str, list[tuple[str, str, str]]] = defaultdict(list)
    for row in read_csv(root / "verdict_check_made_on.csv", missing_ok=True):
        trained[row["check"]].append((row["device"], row["isa"], row["commit"]))
    by_rerun: dict[tuple[tuple[str, str, str], ...], list[dict]] = defaultdict(list)
    for row in read_csv(root / "verdict_check.csv", missing_ok=True):
        if (row["runs"], row["task"], row["claim"]) == (folder, task, claim) \
                and (len(parse_seeds(row["seeds"])),) * 2 == seeds:
            by_rerun[tuple(trained[row["check"]])].append(row | dict(match=_bool(row["match"])))
    return by_rerun


def _bool(cell: str) -> bool:
    """A bool column as csv writes it."""
    return {"True": True, "False": False}[cell]


def checked_elsewhere(checks: dict[tuple[tuple[str, str, str], ...], list[dict]]) -> str | None:
    """What the checks of a verdict (cross_machine_checks) say of it: on which machines and code
    its reruns were trained, and which scores' verdicts moved."""
    notes = []
    for trained, rows in checks.items():
        machines = dict.fromkeys(machine_label(device, isa) for device, isa, _ in trained)
        commits = dict.fromkeys(commit for *_, commit in trained)
        moved = [f"{SCORE_LABELS[r['score']]} {r['committed_verdict']} → {r['rerun_verdict']}"
                 for r in rows if not r["match"]]
        notes.append(f"rerun on {'; '.join(machines) or '?'} at {' and '.join(commits) or '?'}: "
                     f"{', '.join(moved) or 'same verdicts'}")
    return "; ".join(notes) or None


def not_repeated(checks: dict[tuple[str, str], list[dict]]) -> frozenset[str]:
    """The scores whose verdict some check of it (cross_machine_checks) did not repeat."""
    return frozenset(row["score"] for rows in checks.values() for row in rows if not row["match"])


def verdicts_markdown(root: Path) -> str:
    """The claims of VERDICT_FOLDERS as one Markdown table, from their claims.csv: P(A > B)
    [95% CI] for each score, the verdicts read from the intervals (NOT_REPEATED where a
    cross-machine check moved a decided one), what each row rests on (NOT_RERUN for a decided
    verdict that no check has retrained) and where its runs were made. Claims in CLAIMS' order,
    each on its tasks in that claim's order, then in the folders' order."""
    grouped: dict[tuple, dict[str, dict]] = defaultdict(dict)
    machines: dict[tuple[int, str, str], list[dict]] = defaultdict(list)  # (folder, task, algo) -> made_on rows
    for folder_index, (folder, condition) in enumerate(VERDICT_FOLDERS):
        path = root / folder / "claims.csv"
        if not path.exists():
            raise SystemExit(f"{path} is missing: run ddpp-bench leaderboard --runs {root / folder}")
        for row in read_csv(root / folder / "made_on.csv"):
            machines[(folder_index, row["task"], row["algo"])].append(row)
        for row in read_csv(path):
            where = AT_DEFAULTS if untuned(folder, row["task"]) else condition
            grouped[(row["claim"], row["task"], folder_index, where, _seeds(row))][row["score"]] = row
    draws = sorted({row.get("bootstrap_draws") or "?" for rows in grouped.values() for row in rows.values()})
    lines = [f"P(A > B) over seeds with its 95% interval from {' or '.join(_draws(d) for d in draws)} bootstrap draws; "
             f"a decided score reads \"{NOT_REPEATED}\" where a rerun of all its seeds on another machine gave "
             "another verdict.", "",
             "| claim | task, condition | seeds | " + " | ".join(f"P, {label} [CI]" for label in SCORE_LABELS.values())
             + " | verdict | over the family (Holm) | rests on | runs: machine, commit |",
             "|---|---|---|" + "---|" * len(SCORE_LABELS) + "---|---|---|---|"]
    first_of_pair: dict[tuple[str, str], object] = {}
    for claim in CLAIMS:  # one row per pair and task, with every score any of its claims is tested on
        first_of_pair.setdefault((claim.better, claim.worse), claim)
    for claim in first_of_pair.values():
        name = claim.name
        keys = sorted((k for k in grouped if k[0] == name and k[1] in claim.tasks),
                      key=lambda k: (claim.tasks.index(k[1]), k[2]))
        for i, (_, task, folder_index, where, seeds) in enumerate(keys):
            by_score = grouped[keys[i]]
            checks = cross_machine_checks(VERDICT_FOLDERS[folder_index][0], task, name, seeds, root)
            moved = not_repeated(checks)
            decided = any(row["verdict"] in DECIDED for row in by_score.values())
            notes = [note for note in (rests_on(VERDICT_FOLDERS[folder_index][0], task, root), checked_elsewhere(checks),
                                       NOT_RERUN if decided and not checks else None)
                     if note not in (None, "–")]
            runs = "; ".join(_made_on(algo, machines[(folder_index, task, algo)]) for algo in (claim.better, claim.worse))
            cells = [_interval(by_score[score]) if score in by_score else "" for score in SCORE_LABELS]
            lines.append(f"| {f'{_label(claim)} ({claim.source})' if i == 0 else ''} | {task}, {where} | {'+'.join(map(str, seeds))} | "
                         + " | ".join(cells) + f" | {_verdict(by_score, 'verdict', moved)} "
                         f"| {_verdict(by_score, 'verdict_holm', moved)} | {'; '.join(notes) or '–'} | {runs} |")
    return "\n".join(lines) + "\n"


# The README's table of the paper's claims: its reaching claims on each arm under each reading
# of the reward, (folder, task) per column (each arm as a distance, then as printed), and its cloth claim.
PAPER_CLAIM_COLUMNS = tuple((f"final/{STAGES[name].folder}", STAGES[name].task)
                            for reading in (0, 1) for name in (stages[reading] for stages in READING_STAGES.values()))
PAPER_CLAIM_CLOTH = (f"final/{STAGES['cloth'].folder}", STAGES["cloth"].task)


def _headline_score(claim) -> str:
    """The score a paper claim is read by in the README: its own where it names one (stability),
    else the final greedy return."""
    return claim.scores[0] if claim.scores else "final_greedy_return"


def _published_cell(root: Path, folder: str, task: str, claim) -> tuple[str, str, str] | None:
    """(published verdict, "P [CI]", "n + m" seeds) of ``claim`` by its headline score in ``folder``'s
    claims.csv, NOT_REPEATED where a cross-machine check moved a decided one; None if untested."""
    path, score = root / folder / "claims.csv", _headline_score(claim)
    name = claim.name
    rows = [r for r in read_csv(path, missing_ok=True)
            if (r["claim"], r["task"], r["score"]) == (name, task, score)]
    if not rows:
        return None
    row = rows[0]
    word = row["verdict"]
    checks = cross_machine_checks(folder, task, name, _seeds(row), root)
    if word in DECIDED and score in not_repeated(checks):
        word = NOT_REPEATED
    return word, _interval(row), f"{row['seeds_better']} + {row['seeds_worse']}"


def paper_claims_markdown(root: Path) -> str:
    """The paper's claims and what the benchmark finds, for the README: its reaching claims (the
    four comparisons with DQN, Duel DDPP > DDPP and "stably") on both arms under both readings of
    the reward, read by the final greedy return (stability by its own score), then its cloth
    claim, and a sentence saying which reading reproduces the reaching claims, if either does."""
    reaching = [c for c in PAPER_CLAIMS if set(t for _, t in PAPER_CLAIM_COLUMNS) <= set(c.tasks)]
    header = [f"n = {n}, {reading}" for reading in ("as a distance", "as printed") for n in READING_STAGES]
    lines = ["| paper claim (Figs. 5-6, `paper` protocol) | " + " | ".join(header) + " |",
             "|---|" + "---|" * len(header)]
    held = defaultdict(list)  # reading -> one bool per tested cell
    seeds = set()
    for claim in reaching:
        label = _label(claim)
        if claim.scores == (STABILITY,):
            label += ", more stable (largest greedy drop)"
        cells = []
        for folder, task in PAPER_CLAIM_COLUMNS:
            cell = _published_cell(root, folder, task, claim)
            cells.append("not yet run" if cell is None else f"{cell[0]} {cell[1]}")
            if cell is not None:
                seeds.add(cell[2])
                held["printed" if task in PRINTED_REWARD_TASKS else "distance"].append(cell[0] == "holds")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    cloth_claim = next(c for c in PAPER_CLAIMS if PAPER_CLAIM_CLOTH[1] in c.tasks)
    cloth = _published_cell(root, *PAPER_CLAIM_CLOTH, cloth_claim)
    lines += ["", f"P(A > B) of the final greedy return (stability: minus its largest drop between iterations) over "
                  f"{' or '.join(sorted(seeds)) or 'no'} seeds [95% CI]; holds / refuted: the interval lies above / "
                  f"below 0.5. The cloth (Fig. 9): {_label(cloth_claim)} on "
                  f"{PAPER_CLAIM_CLOTH[1]}: " + ("not yet run" if cloth is None else f"{cloth[0]} {cloth[1]} over {cloth[2]} seeds")
              + ".", ""]
    total = len(reaching) * 2
    summary = {reading: f"{sum(held[reading])} of {len(held[reading])}"
                        + ("" if len(held[reading]) == total else f" tested (of {total})")
               for reading in ("distance", "printed")}
    reproduced = [reading for reading in ("distance", "printed") if all(held[reading])]
    if any(len(held[reading]) < total for reading in ("distance", "printed")):
        verdict_sentence = "Which reading reproduces the paper is open until both have run."
    elif len(reproduced) == 1:
        verdict_sentence = (f"The reading {'as printed' if reproduced == ['printed'] else 'as a distance'} reproduces "
                            "every reaching claim of the paper; the other does not.")
    else:
        verdict_sentence = f"{'Both readings reproduce' if reproduced else 'Neither reading reproduces'} every reaching claim of the paper."
    lines.append(f"The paper's reaching claims that hold: as a distance, {summary['distance']}; "
                 f"as printed, {summary['printed']}. {verdict_sentence}")
    return "\n".join(lines) + "\n"


def _draws(count: str) -> str:
    return f"{int(count):,}" if count.isdigit() else count


def generated_blocks(text: str) -> dict[str, str]:
    """{file name: the block's text} of every generated block in a doc."""
    return {m.group(1): m.group(2) for m in BLOCK_PATTERN.finditer(text)}


def with_blocks_filled(text: str, root: Path) -> str:
    """``text`` with every generated block holding its file's current text (``root``: the
    folder the names are relative to)."""
    def fill(m: re.Match) -> str:
        path = root / m.group(1)
        if not path.is_file():
            raise SystemExit(f"a generated block names {m.group(1)}, which {root} does not hold")
        body = path.read_text()
        return BLOCK_BEGIN.format(name=m.group(1)) + "\n" + body + BLOCK_END.format(name=m.group(1))
    return BLOCK_PATTERN.sub(fill, text)


def regenerate(cfg: ResultsConfig) -> None:
    # Imported here: the leaderboard loads rliable and matplotlib, which the README check needs not.
    from ddpp_bench.evidence.diagnosis import DiagnosisConfig, summarize
    from ddpp_bench.evidence.leaderboard import LeaderboardConfig, build

    if not cfg.root.is_dir():
        raise SystemExit(f"no results folder {cfg.root}")
    for folder in FOLDERS:
        build(LeaderboardConfig(runs=cfg.root / folder, plots=cfg.plots, bootstrap_reps=cfg.bootstrap_reps))
    if (cfg.root / "diagnosis").is_dir():
        summarize(DiagnosisConfig(runs=cfg.root / "diagnosis"))
    summarize(DiagnosisConfig(runs=cfg.root / REPORTED_RUNS, out=cfg.root / REPORTED_DIAGNOSIS))
    table = verdicts_markdown(cfg.root)
    atomic_write_text(cfg.root / "verdicts.md", table)
    print(f"wrote {cfg.root / 'verdicts.md'}")
    atomic_write_text(cfg.root / PAPER_CLAIMS_FILE, paper_claims_markdown(cfg.root))
    print(f"wrote {cfg.root / PAPER_CLAIMS_FILE}")
    for path in paper_figures.write(cfg.root, cfg.plots):
        print(f"wrote {path}")
    for doc in [] if cfg.docs_root is None else [cfg.docs_root / d for d in DOCS if (cfg.docs_root / d).is_file()]:
        text = doc.read_text()
        if generated_blocks(text):
            atomic_write_text(doc, with_blocks_filled(text, cfg.docs_root))
            print(f"wrote the generated blocks of {doc}")


@command
def main() -> None:
    regenerate(tyro.cli(ResultsConfig))


if __name__ == "__main__":
    main()
