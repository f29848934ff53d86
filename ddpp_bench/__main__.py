"""``ddpp-bench <command> [--help]``, also ``python -m ddpp_bench <command>``: every CLI of the
project under one name. A command's module is imported only when it runs, so ``--help`` of one
never loads another's dependencies."""

from __future__ import annotations

import importlib
import sys

from ddpp_bench.cli import INTERRUPTED

# command -> (module, its entry point, what it does)
COMMANDS = {
    "run": ("ddpp_bench.run", "main", "train (or resume) one run"),
    "evaluate": ("ddpp_bench.evaluate", "main", "greedy episodes of a run's checkpoint, optionally as videos"),
    "sweep": ("ddpp_bench.sweep", "main", "a grid of runs over tasks, algorithms and seeds"),
    "verdict-check": ("ddpp_bench.evidence.verdict_check", "main", "retrain a claim's seeds here and compare the verdicts"),
    "rerun": ("ddpp_bench.evidence.rerun", "main", "train published runs again from their config.json and compare"),
    "experiments": ("ddpp_bench.evidence.experiments", "main", "the reported stages (results/final/) as sweeps, resumable"),
    "tune": ("ddpp_bench.tune", "main", "an Optuna study of an algorithm's settings"),
    "leaderboard": ("ddpp_bench.evidence.leaderboard", "main", "interval estimates, claims and plots of a runs folder"),
    "reference": ("ddpp_bench.evidence.reference", "main", "the random, never-move and planner reference returns"),
    "bench": ("ddpp_bench.bench.__main__", "cli", "throughput benchmarks (env, learner, collect, visibility, cloth)"),
    "diagnosis": ("ddpp_bench.evidence.diagnosis", "main", "what holds agents at never-move under the paper's protocol"),
    "exploration-probe": ("ddpp_bench.evidence.exploration_probe", "main", "how close untrained agents' exploration comes to the target"),
    "results": ("ddpp_bench.evidence.results", "main", "regenerate the published archive results/ from its runs"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    return "usage: ddpp-bench <command> [--help]\n\ncommands:\n" + "\n".join(
        f"  {name:<{width}}  {summary}" for name, (_, _, summary) in COMMANDS.items())


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        raise SystemExit(f"ddpp-bench: unknown command {name!r}; valid: {', '.join(COMMANDS)}")
    module, entry, _ = COMMANDS[name]
    sys.argv = [f"ddpp-bench {name}", *rest]  # what tyro shows in the command's usage line
    try:
        command = getattr(importlib.import_module(module), entry)
    except KeyboardInterrupt:  # Ctrl-C while the command's libraries load, before its own handler
        print(f"ddpp-bench {name}: interrupted", file=sys.stderr)
        raise SystemExit(INTERRUPTED) from None
    command()


if __name__ == "__main__":
    main()
