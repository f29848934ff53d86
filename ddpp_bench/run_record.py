"""What a run folder's records say, read without torch or the simulator: ``config.json`` (the
run's settings) and ``metrics.csv`` (one row per iteration, refused when malformed), for the
commands that make no env (the leaderboard, a study's best); and how many threads a run gets.
``run_folder.RunFolder`` writes them."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
from pathlib import Path
from typing import get_args

from ddpp_bench.agents import REGISTRY
from ddpp_bench.choices import STEP_REWARD_BOUNDS, TaskId
from ddpp_bench.config import CONFIG_FIELDS, PROTOCOLS, DemoConfig, ProtocolName, RunConfig
from ddpp_bench.cli import one_line
from ddpp_bench.io import check_file, code_state, publishes

# Where runs made before the reference table moved into the package recorded it.
LEGACY_REFERENCE = "runs/reference_returns.csv"


def available_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def with_threads(cfg: RunConfig, processes: int = 1, run_dir: Path | None = None) -> RunConfig:
    """``cfg`` with its torch thread count resolved: as given; else as the run's config.json
    recorded it (a resumed run keeps its numbers); else this machine's cores shared among
    ``processes`` processes training side by side. ``run_dir``: where the run's folder lies
    (default cfg.run_dir)."""
    run_dir = Path(run_dir or cfg.run_dir)
    recorded = read_run_record(run_dir).get("torch_threads") if (run_dir / "config.json").exists() else None
    if cfg.torch_threads is not None:
        if recorded not in (None, cfg.torch_threads):
            print(f"{run_dir}: resumed with {cfg.torch_threads} torch threads where it started with {recorded}: its "
                  "numbers may differ in their last bits from an uninterrupted run's (its record lists both)")
        return cfg
    return dataclasses.replace(cfg, torch_threads=recorded or max(1, available_cores() // processes))


def check_reportable(out_root: Path, allow_dirty: bool) -> None:
    """Refuse to train into the published archive (results/) from uncommitted code: a reported
    run must name the code that made it. ``allow_dirty`` overrides (its record says dirty)."""
    if not allow_dirty and publishes(out_root) and code_state()["dirty"]:
        raise SystemExit(f"{out_root} is in the published archive (results/) and the code has uncommitted changes "
                         "(git status); commit them first, or pass --allow-dirty to train anyway")


class InvalidRun(SystemExit):
    """A run folder whose records are not a ddpp-bench run's (checked_run): ``path``, the file (or
    the folder) at fault, and ``why``; its message is one line naming both. A SystemExit, so that
    a command that reads one run stops with it, while one that reads many (collect) lists it as
    skipped and reads on."""

    def __init__(self, path: Path, why: str):
        self.path, self.why = Path(path), why
        super().__init__(f"{path}: {why}")


# The columns every reader relies on, in every metrics.csv ever written (later columns, such as
# the DDPP sub-problems' or the start state's values, are optional: older runs lack them).
REQUIRED_METRICS = ("iteration", "samples", "train_return_mean", "train_return_std", "greedy_return",
                    "gradient_steps", "wall_seconds")
# Blank where no greedy episode ran (eval_episodes = 0); the other required columns always hold
# a number, the optional ones may be blank where they do not apply.
GREEDY_PREFIX = "greedy_"
COUNTS = ("samples", "gradient_steps", "subproblem_cap_hits", "subproblems_converged", "masked_steps")  # whole, >= 0
RETURNS = ("train_return_mean", "greedy_return")  # means of episode returns
# Columns that cannot be negative (spreads, distances, losses, entropies) or lie in [0, 1]
# (success rates, the cloth's red fraction), by how their names end.
AT_LEAST_ZERO = ("_std", "l1_dist", "_loss", "_entropy")
FRACTIONS = ("success", "red_fraction")
# No metric of a run comes near this (returns of 30 rewards of order 1, values of order 1/(1-γ),
# losses, seconds): a cell beyond it is damage, and would overflow the leaderboard's sums.
LARGEST_METRIC = 1e12


def read_metrics(path: Path) -> list[dict[str, str]]:
    """A metrics.csv's rows, refused (InvalidRun naming the file and line) unless its header holds
    every REQUIRED_METRICS column once, row k is iteration k, every value is a finite number or
    empty, the required columns but the greedy ones are never empty, and samples grow."""
    def bad(why: str):
        raise InvalidRun(path, f"{why}; the file is not a ddpp-bench run's metrics")

    try:
        check_file(path)
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            header, rows = reader.fieldnames, list(reader)
    except FileNotFoundError:
        raise InvalidRun(path, "no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        bad(f"unreadable ({type(err).__name__}: {err})")
    if not header:
        bad("empty, not even a header")
    if len(set(header)) != len(header):
        bad(f"a column appears twice ({', '.join(sorted({h for h in header if header.count(h) > 1}))})")
    if missing := [c for c in REQUIRED_METRICS if c not in header]:
        bad(f"no {', '.join(missing)} column")
    samples = -1.0
    for line, row in enumerate(rows, start=2):  # line 1 is the header
        if None in row or None in row.values():
            bad(f"line {line} has the wrong number of columns")
        if row["iteration"] != str(line - 1):
            bad(f"line {line}: iteration {row['iteration']!r} where {line - 1} belongs")
        for key, value in row.items():
            try:
                number = float(value) if value != "" else 0.0
            except ValueError:
                number = math.nan
            if not math.isfinite(number):
                bad(f"line {line}: {key} is {value!r}, not a finite number")
            if abs(number) > LARGEST_METRIC:
                bad(f"line {line}: {key} is {value}, beyond any run's ({LARGEST_METRIC:g})")
            if value == "" and key in REQUIRED_METRICS and not key.startswith(GREEDY_PREFIX):
                bad(f"line {line}: {key} is blank")
            if value != "" and ((key.endswith(AT_LEAST_ZERO) and number < 0)
                                or (key.endswith(FRACTIONS) and not 0 <= number <= 1)):
                bad(f"line {line}: {key} is {value}, outside " + ("[0, 1]" if key.endswith(FRACTIONS) else "[0, inf)"))
            if value != "" and ((key in COUNTS and (number < 0 or number != int(number)))
                                or (key == "wall_seconds" and number < 0)):
                bad(f"line {line}: {key} is {value}, not a " + ("whole number >= 0" if key in COUNTS else "time >= 0"))
        if float(row["samples"]) <= samples:
            bad(f"line {line}: samples {row['samples']} do not grow")
        samples = float(row["samples"])
    return rows


@dataclasses.dataclass(frozen=True)
class CheckedRun:
    """A run folder whose config.json and metrics.csv passed checked_run: its record and rows."""

    dir: Path
    record: dict
    rows: list[dict[str, str]]

    @property
    def finished(self) -> bool:
        return len(self.rows) == self.record["iterations"]


def checked_run(run_dir: Path) -> CheckedRun:
    """A run folder's records, checked against each other before anything reads them: config.json
    (read_run_record) naming the task, algorithm and seed the folder's path does, and metrics.csv
    (read_metrics) with no more rows than the iterations the
    record asks for, and a greedy return in every row where the run evaluates. InvalidRun, naming
    the file and the fault, otherwise."""
    run_dir = Path(run_dir)
    record = read_run_record(run_dir)
    task, algo, seed = record["task"], record["algo"], record.get("seed")
    if (task, algo) != (run_dir.parent.parent.name, run_dir.parent.name) \
            or (seed is not None and run_dir.name != f"seed_{seed}"):  # <out-root>/<task>/<algo>/seed_<seed>
        raise InvalidRun(run_dir / "config.json", f"records seed {seed} of {task} {algo}, but the folder lies at "
                         f"{run_dir.parent.parent.name}/{run_dir.parent.name}/{run_dir.name}: a copied or moved run "
                         "is not this one")
    path = run_dir / "metrics.csv"
    rows = read_metrics(path)
    per_iteration = record.get("episodes_per_iteration", 1_000_000) * record.get("steps_per_episode", 1_000_000)
    for line, row in enumerate(rows, start=2):
        if float(row["samples"]) > (line - 1) * per_iteration:
            raise InvalidRun(path, f"line {line}: samples {row['samples']} are more than {line - 1} iteration(s) of "
                                   f"{per_iteration} steps (config.json) hold")
    if len(rows) > record["iterations"]:
        raise InvalidRun(path, f"{len(rows)} rows, but config.json asks for {record['iterations']} iterations; "
                               "one of them is not this run's")
    if "steps_per_episode" in record:  # an episode's return is at most T steps of the task's reward
        steps, (worst, best) = record["steps_per_episode"], STEP_REWARD_BOUNDS[record["task"]]
        for line, row in enumerate(rows, start=2):
            for key in RETURNS:
                if row[key] != "" and not steps * worst <= float(row[key]) <= steps * best:
                    raise InvalidRun(path, f"line {line}: {key} is {row[key]}, beyond what {steps} steps of "
                                           f"{record['task']}'s reward can sum to ([{steps * worst:g}, {steps * best:g}])")
    if record.get("eval_episodes", 1) != 0:
        if blank := [line for line, row in enumerate(rows, start=2) if row["greedy_return"] == ""]:
            raise InvalidRun(path, f"line {blank[0]}: greedy_return blank, but config.json evaluates "
                                   f"{record.get('eval_episodes', 'the default number of')} greedy episode(s) "
                                   "every iteration")
    return CheckedRun(run_dir, record, rows)


RECORD_TYPES = {"commit": str, "hardware": str, "machine": dict, "starts": list, "protocol": str,
                "agent_obs": str, "demos": dict}
RECORD_TYPE_NAMES = {str: "text", dict: "JSON object", list: "JSON list"}


def _no_constant(name: str):
    """A record holds finite numbers: JSON's NaN and Infinity are refused (json reads them)."""
    raise ValueError(f"{name} is not a number a run records")


def read_run_record(run_dir: Path) -> dict:
    """A run folder's config.json as recorded, refused (InvalidRun naming the file) if it is
    missing, not JSON, or lacks the task, the algorithm or a whole number of iterations."""
    path = Path(run_dir) / "config.json"
    try:
        check_file(path)
        record = json.loads(path.read_text(), parse_constant=_no_constant)
        if not isinstance(record, dict):
            raise TypeError(f"a JSON {type(record).__name__}, not an object")
        missing = [key for key in ("task", "algo", "iterations") if key not in record]
    except FileNotFoundError:
        raise InvalidRun(path, "no such file: the folder is not a run folder") from None
    except (OSError, ValueError, TypeError, RecursionError) as err:  # RecursionError: JSON nested too deep
        raise InvalidRun(path, f"not a run's record ({type(err).__name__}: {one_line(err)})") from None
    if missing:
        raise InvalidRun(path, f"not a run's record (no {', '.join(missing)})")
    for key, names, what in (("task", get_args(TaskId), "task"), ("algo", REGISTRY, "algorithm")):
        if record[key] not in names:
            raise InvalidRun(path, f"{key} is {record[key]!r}, no {what} of this version of ddpp-bench")
    for key, least in (("iterations", 1), ("eval_episodes", 0), ("seed", 0), ("episodes_per_iteration", 1),
                       ("steps_per_episode", 1)):
        value = record.get(key, least)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise InvalidRun(path, f"{key} is {value!r}, not a whole number >= {least}")
    for key, kind in RECORD_TYPES.items():  # what the readers take from a record, where it has it
        if key in record and not isinstance(record[key], kind):
            raise InvalidRun(path, f"{key} is {record[key]!r}, not a {RECORD_TYPE_NAMES[kind]}")
    if "protocol" in record and record["protocol"] not in get_args(ProtocolName):
        raise InvalidRun(path, f"protocol is {record['protocol']!r}, none of {', '.join(get_args(ProtocolName))}")
    preset = PROTOCOLS.get(record.get("protocol"))
    if preset is not None and record.get("agent_obs", preset.agent_obs) != preset.agent_obs:
        raise InvalidRun(path, f"agent_obs is {record['agent_obs']!r}, but protocol {record['protocol']!r} "
                               f"observes {preset.agent_obs!r}")
    return record


def load_run_config(run_dir: Path) -> RunConfig:
    """The RunConfig a run folder's config.json records."""
    record = read_run_record(run_dir)
    fields = {f.name for f in dataclasses.fields(RunConfig)}
    kwargs = {k: v for k, v in record.items() if k in fields}
    try:
        for cls, name in CONFIG_FIELDS.items():
            if name in kwargs:  # a group added after the run was made keeps its defaults
                kwargs[name] = cls(**kwargs[name])
        kwargs["demos"] = DemoConfig(**kwargs.get("demos", {}))  # runs made before demonstrations existed have none
        kwargs["protocol"] = recorded_protocol(record)
        kwargs["out_root"] = Path(kwargs["out_root"])
        if kwargs.get("reference") in (None, LEGACY_REFERENCE):  # the table now ships with the package
            kwargs["reference"] = None
        else:
            kwargs["reference"] = Path(kwargs["reference"])
        return RunConfig(**kwargs)
    except (KeyError, TypeError, ValueError) as err:
        raise InvalidRun(Path(run_dir) / "config.json", f"does not hold a run's settings "
                                                        f"({type(err).__name__}: {err})") from None


def machine_label(device: str, isa: str) -> str:
    """A machine as provenance names it, from its fields (recorded_device_isa): the device and, on
    the CPU, the instruction set torch ran its kernels for, e.g. "AMD EPYC (2 cores), AVX2". Two
    machines of one model name may differ there, and runs repeat bit for bit only within one."""
    return f"{device}, {isa}" if isa else device


def recorded_device_isa(record: dict) -> tuple[str, str]:
    """The machine that trained a run (its config.json's, the latest start's) as fields: its
    device, and the instruction set torch ran on the CPU ("" on a GPU, or for a run made before
    the machine was recorded, which names the device alone)."""
    if "machine" not in record:
        return record.get("hardware", "?"), ""
    info = record["machine"]
    cpu_run = info.get("device") == info.get("cpu")
    return info.get("device", "?"), (info.get("torch_cpu_capability") or "") if cpu_run else ""


def short_machine(device: str, isa: str) -> str:
    """A machine as the tables name it: ("AMD EPYC (2 cores)", "AVX2") -> "EPYC AVX2",
    ("Intel(R) Xeon(R) Processor (2 cores)", "") -> "Xeon"."""
    name = re.sub(r"\((R|TM)\)|\(\d+ cores\)|\b(Processor|CPU|Intel|AMD)\b|,", "", device)
    return " ".join(name.split() + ([isa] if isa else [])) or device


def recorded_protocol(record: dict) -> str:
    """The protocol a config.json records; runs made before protocols were named are "paper"
    unless they had demonstrations or another observation ("custom")."""
    if "protocol" in record:
        return record["protocol"]
    plain = record.get("demos", {}) in ({}, dataclasses.asdict(DemoConfig())) and record.get("agent_obs", "pixels") == "pixels"
    return "paper" if plain else "custom"


def differing_settings(recorded: dict, wanted: dict) -> list[str]:
    """The keys of two ``RunConfig.identity()`` dicts whose values differ; inside a nested group
    (the agent's settings, the demonstrations) as ``group.field``."""
    diff = []
    for key in sorted(set(recorded) | set(wanted)):
        old, new = recorded.get(key), wanted.get(key)
        if isinstance(old, dict) and isinstance(new, dict):
            diff += [f"{key}.{k}" for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
        elif old != new:
            diff.append(key)
    return diff
