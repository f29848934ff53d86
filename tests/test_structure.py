"""The package's structure: no import cycles, every import from its own layer group or a lower
layer (docs/layout.md), and the typed CLI choices match what is registered."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import get_args

from mani_skill.utils.registration import REGISTERED_ENVS

from ddpp_bench.agents import REGISTRY, AlgoName, config_type
from ddpp_bench.config import CONFIG_FIELDS
from ddpp_bench.tasks import DiscreteTaskEnv, TaskId

PACKAGE = Path(__file__).resolve().parent.parent / "ddpp_bench"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The package modules ``path`` imports anywhere (function-level imports included)."""
    here = _module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1] + ([base] if base else []))
            names = [base] + [f"{base}.{alias.name}" for alias in node.names]
        else:
            continue
        found |= {name for name in names if name in modules and name != here}
    return found


def test_no_import_cycles():
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {name: _imports(path, set(files)) for name, path in files.items()}
    # A package's __init__ importing its own submodules is how packages work, not a cycle.
    for name in graph:
        graph[name] = {dep for dep in graph[name] if not name.startswith(dep + ".")}
    state: dict[str, str] = {}

    def visit(name: str, trail: list[str]):
        state[name] = "open"
        for dep in sorted(graph[name]):
            assert state.get(dep) != "open", "import cycle: " + " -> ".join(trail[trail.index(dep):] + [dep])
            if dep not in state:
                visit(dep, trail + [dep])
        state[name] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])


# The README's layers, lowest first: (layer, group, module prefixes). A module may import its
# own group and any lower layer; groups of one layer (the agents and the envs) do not know each
# other.
LAYERS = [
    (0, "foundation", ("ddpp_bench", "ddpp_bench.choices", "ddpp_bench.io", "ddpp_bench.machine", "ddpp_bench.cli",
                       "ddpp_bench.package_data",
                       "ddpp_bench.observations", "ddpp_bench.assets", "ddpp_bench.reference_table")),
    (1, "simulation", ("ddpp_bench.tasks", "ddpp_bench.robots", "ddpp_bench.cloth")),
    (2, "agents", ("ddpp_bench.agents",)),
    (2, "envs", ("ddpp_bench.task_env", "ddpp_bench.cpu_vector_env", "ddpp_bench.envs")),
    (3, "experiment", ("ddpp_bench.config", "ddpp_bench.rollout", "ddpp_bench.run_record", "ddpp_bench.run_folder",
                       "ddpp_bench.memory_budget", "ddpp_bench.evaluate")),
    (4, "training", ("ddpp_bench.training",)),
    (5, "commands", ("ddpp_bench.run", "ddpp_bench.sweep", "ddpp_bench.ray_backend", "ddpp_bench.tune", "ddpp_bench.bench")),
    # the evidence layer (what the benchmark publishes), in its own order; nothing below imports it
    (6, "evidence: data", ("ddpp_bench.evidence", "ddpp_bench.evidence.stages", "ddpp_bench.evidence.stats",
                           "ddpp_bench.evidence.claims")),
    (7, "evidence: readers", ("ddpp_bench.evidence.collect", "ddpp_bench.evidence.report", "ddpp_bench.evidence.reference",
                              "ddpp_bench.evidence.rerun")),
    (8, "evidence: tables", ("ddpp_bench.evidence.leaderboard", "ddpp_bench.evidence.diagnosis",
                             "ddpp_bench.evidence.exploration_probe", "ddpp_bench.evidence.experiments",
                             "ddpp_bench.evidence.paper_figures")),
    (9, "evidence: publishing", ("ddpp_bench.evidence.verdict_check", "ddpp_bench.evidence.results")),
    (10, "entry point", ("ddpp_bench.__main__",)),
]


def _layer(module: str) -> tuple[int, str]:
    """The (layer, group) of the longest prefix that names ``module`` or a package above it."""
    matches = [(len(prefix), layer, group) for layer, group, prefixes in LAYERS for prefix in prefixes
               if module == prefix or module.startswith(prefix + ".")]
    assert matches, f"{module} is in no layer of tests/test_structure.py's LAYERS (and docs/layout.md)"
    _, layer, group = max(matches)
    return layer, group


def test_every_import_goes_to_its_own_group_or_a_lower_layer():
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    wrong = []
    for name, path in sorted(files.items()):
        layer, group = _layer(name)
        for dep in sorted(_imports(path, set(files))):
            if name.startswith(dep + "."):  # a package's __init__ is its own
                continue
            dep_layer, dep_group = _layer(dep)
            if dep_group != group and dep_layer >= layer:
                wrong.append(f"{name} ({group}) imports {dep} ({dep_group})")
    assert not wrong, "layer inversions: " + "; ".join(wrong)


def test_the_core_never_imports_the_evidence_layer():
    """The product (tasks, agents, envs, the run's machinery and the commands a user trains with)
    imports nothing of ddpp_bench.evidence, even inside a function."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    core = {name: path for name, path in files.items()
            if not name.startswith("ddpp_bench.evidence") and name != "ddpp_bench.__main__"}
    assert {"ddpp_bench.training", "ddpp_bench.run", "ddpp_bench.tasks.planar_reach", "ddpp_bench.evaluate"} <= set(core)
    wrong = {name: sorted(dep for dep in _imports(path, set(files)) if dep.startswith("ddpp_bench.evidence"))
             for name, path in core.items()}
    assert not {name: deps for name, deps in wrong.items() if deps}


def test_typed_choices_match_the_registries():
    tasks = {env_id for env_id, spec in REGISTERED_ENVS.items() if issubclass(spec.cls, DiscreteTaskEnv)}
    assert set(get_args(TaskId)) == tasks
    assert tuple(REGISTRY) == get_args(AlgoName)
    assert all(config_type(algo) in CONFIG_FIELDS for algo in REGISTRY)


def test_one_command_runs_every_cli():
    import subprocess
    import sys
    from importlib.metadata import entry_points

    from ddpp_bench.__main__ import COMMANDS

    assert [e.value for e in entry_points(group="console_scripts") if e.name == "ddpp-bench"] == ["ddpp_bench.__main__:main"]
    listed = subprocess.run([sys.executable, "-m", "ddpp_bench"], capture_output=True, text=True, check=True).stdout
    assert all(f"  {name} " in listed for name in COMMANDS)
    unknown = subprocess.run([sys.executable, "-m", "ddpp_bench", "trian"], capture_output=True, text=True)
    assert unknown.returncode != 0 and unknown.stderr.strip().startswith("ddpp-bench: unknown command 'trian'; valid: run")
    helped = subprocess.run([sys.executable, "-m", "ddpp_bench", "leaderboard", "--help"], capture_output=True,
                            text=True, check=True).stdout
    assert "usage: ddpp-bench leaderboard" in helped


def test_the_schedule_is_declared_once_and_reaches_every_run():
    import dataclasses

    from ddpp_bench.config import RunConfig, Schedule
    from ddpp_bench.sweep import SweepConfig
    from ddpp_bench.tune import TuneConfig

    names = {f.name for f in dataclasses.fields(Schedule)}
    assert names == {"iterations", "episodes_per_iteration", "steps_per_episode", "eval_episodes"}
    for cli in (RunConfig, SweepConfig, TuneConfig):
        assert issubclass(cli, Schedule) and not names & set(vars(cli).get("__annotations__", {})), cli
    schedule = dict(iterations=3, episodes_per_iteration=2, steps_per_episode=7, eval_episodes=4)
    (job,) = SweepConfig(tasks=["PlanarReach6-v1"], algos=["dqn"], seeds="0", **schedule).jobs()
    (run,) = TuneConfig(algo="dqn", seeds="100", objective_iterations=1, **schedule).run_configs({}, "trial_0")
    assert job.schedule() == run.schedule() == schedule
    assert SweepConfig(tasks=["FlipCloth-v0"], algos=["dqn"], seeds="0").jobs()[0].schedule() == dict(
        iterations=16, episodes_per_iteration=5, steps_per_episode=30, eval_episodes=10)


# Where a task id may be written outside tasks/: the CLI's Literal choices and the experiments'
# data (the stage table and the claims). Elsewhere a module asks the task class what it needs.
TASK_ID_HOMES = {"ddpp_bench.choices", "ddpp_bench.evidence.claims", "ddpp_bench.evidence.stages"}


def _names_of_tasks(path: Path) -> list[str]:
    """String constants of ``path`` that name a task, leaving out docstrings (of modules,
    classes, functions and fields) and the defaults of dataclass fields (a CLI's default task)."""
    tree = ast.parse(path.read_text())
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            skipped.add(id(node.value))  # a string standing alone: documentation
        if isinstance(node, ast.ClassDef):
            for statement in node.body:
                if isinstance(statement, ast.AnnAssign) and statement.value is not None:
                    skipped |= {id(sub) for sub in ast.walk(statement.value)}
    return [f"line {node.lineno}: {node.value!r}" for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skipped
            and any(family in node.value for family in ("PlanarReach", "FlipCloth"))]


def test_no_module_outside_tasks_names_a_task():
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = _module_name(path)
        if name.startswith("ddpp_bench.tasks") or name in TASK_ID_HOMES:
            continue
        if names := _names_of_tasks(path):
            found[name] = names
    assert not found, f"task ids outside tasks/ (ask the task class instead): {found}"


def test_every_task_names_reference_policies_the_reference_computes():
    from ddpp_bench.evidence.reference import REFERENCE_ROWS
    from ddpp_bench.reference_table import REFERENCE_POLICIES
    from ddpp_bench.tasks import task_class

    for task in get_args(TaskId):
        facts = task_class(task)
        assert "random" in facts.reference_policies and set(facts.reference_policies) <= set(REFERENCE_POLICIES)
        for planner in ("planner", "greedy_planner"):
            if planner in facts.reference_policies:
                assert (planner, facts.reference_planner) in REFERENCE_ROWS, task
