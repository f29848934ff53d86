"""What a training run is: ``RunConfig`` (the CLI of ``python -m ddpp_bench.run``), the
per-algorithm hyperparameter groups, planner demonstrations and the named protocols; and
``RayConfig``, how a sweep's runs go to a Ray cluster."""

from __future__ import annotations

import dataclasses
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from ddpp_bench.agents import REGISTRY, AlgoName, check_algo, config_type
from ddpp_bench.choices import EPISODE_STEPS, AgentObs, SimBackend, TaskId, TorchDevice, check_choice

# Which RunConfig field holds each algorithm's hyperparameters (the CLI groups --ddpp.*, ...).
CONFIG_FIELDS = {entry.config: entry.group for entry in REGISTRY.values()}

# A run's env seeds (rollout.py): its training episodes count up from seed * SEED_STRIDE, and its
# greedy evaluations from EVAL_SEED_OFFSET above that (no evaluation reuses a training episode's seed).
SEED_STRIDE = 100_003
EVAL_SEED_OFFSET = 1_000_000
# ManiSkill seeds its episodes with numpy's RandomState, which takes seeds below 2**32: the largest
# run seed whose env seeds all stay below it (the agent's torch generators take any of these).
MAX_SEED = (2**32 - EVAL_SEED_OFFSET - SEED_STRIDE) // SEED_STRIDE
# More torch threads than any machine's cores only contend; 10,000 never start (the process hangs).
MAX_THREADS = 1024
_SEED_PART = re.compile(r"(\d+)(?:(-)(\d*))?", re.ASCII)  # 0-9 only, not other scripts' digits


def parse_seeds(text: str, flag: str = "--seeds") -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,7' -> [0, 2, 7]; '100-101,5' -> [100, 101, 5]: the one
    reading of a seed list (sweep, tune, experiments, the stage table). Refused (ValueError
    naming ``flag``): an empty or open part ('0-', '-3', '1,,2'), a range that runs backwards,
    a seed above MAX_SEED (checked before any range is expanded) and a seed given twice."""
    seeds: list[int] = []
    for part in text.split(","):
        match = _SEED_PART.fullmatch(part.strip())
        if match is None or (match[2] and not match[3]):
            what = repr(part.strip()) if part.strip() else "an empty part"
            raise ValueError(f"bad {flag} '{text}': {what} is not a seed or a range low-high of seeds "
                             "(e.g. 0-4, or 0,2,7)")
        low, high = int(match[1]), int(match[3] or match[1])
        if high < low:
            raise ValueError(f"bad {flag} '{text}': the range {part.strip()} is empty (write it low-high)")
        if high > MAX_SEED:
            raise ValueError(f"bad {flag} '{text}': seed {high} is above {MAX_SEED}, the largest whose episode seeds "
                             "numpy's RandomState (ManiSkill's) takes")
        seeds += range(low, high + 1)
    if twice := sorted(seed for seed, n in Counter(seeds).items() if n > 1):
        raise ValueError(f"bad {flag} '{text}': seed(s) {', '.join(map(str, twice[:5]))} given twice; "
                         "each seed is one run")
    return seeds


@dataclass
class DemoConfig:
    """Planner demonstrations: the planner's episode (its plan in ``RunConfig.reference``,
    replayed in the env) stored in the agent's memory beside its own samples, at the start of
    an iteration. They are not the agent's samples: they count as no env steps and so move no
    schedule (ε decay, gradient steps per sample, the samples axis). DDPP's local memory drops
    them with their iteration, as it does its own samples."""

    episodes_per_iteration: int = 0
    """Planner episodes stored per demonstration iteration (0: none, the paper's protocol). The
    reaching tasks are deterministic, so every copy holds the same 30 transitions."""
    iterations: int | None = None
    """How many iterations, from the first, get them (None: every iteration)."""

    def __post_init__(self):
        if self.episodes_per_iteration < 0 or (self.iterations is not None and self.iterations < 0):
            raise ValueError(f"demos: episodes_per_iteration and iterations must be >= 0, got {self}")

    def episodes_at(self, iteration: int) -> int:
        """Demonstration episodes stored at the start of ``iteration`` (0-based)."""
        return self.episodes_per_iteration if self.iterations is None or iteration < self.iterations else 0


@dataclass(frozen=True)
class Protocol:
    """A named experimental condition that runs are reported under: what agents get besides
    the task and their own samples (results/DIAGNOSIS.md has the evidence behind each)."""

    description: str
    agent_obs: AgentObs = "pixels"
    demos: DemoConfig = field(default_factory=DemoConfig)
    episodes_per_iteration: int | None = None
    """M, the agent's own episodes per iteration, where the protocol sets it (None: the schedule's)."""


PROTOCOLS = {
    "paper": Protocol("The paper's: the task's image, the agent's own samples only."),
    "planner_demos": Protocol("The paper's, plus the planner's episode in the memory at the start of every "
                              "iteration (30 transitions each, 420 in a 2,100-sample run, not the agent's samples).",
                              demos=DemoConfig(episodes_per_iteration=1)),
    "planner_demos_in_budget": Protocol("planner_demos with the demonstrations counted in the budget: 4 own episodes "
                                        "and the planner's per iteration, 150 transitions as the paper's 5 own "
                                        "(1,680 own samples and 420 demonstrated in 14 iterations).",
                                        demos=DemoConfig(episodes_per_iteration=1), episodes_per_iteration=4),
}
ProtocolName = Literal["paper", "planner_demos", "planner_demos_in_budget", "custom"]


# The per-algorithm hyperparameter groups (CLI: --ddpp.*, --dqn.*, ...), declared once for every
# CLI that trains (run, sweep, tune): a field per config type of the registry, named by its group.
AgentConfigGroups = dataclasses.make_dataclass("AgentConfigGroups", [
    (group, Annotated[config, tyro.conf.arg(help="Hyperparameters of " + ", ".join(
        name for name, entry in REGISTRY.items() if entry.group == group) + ".")], field(default_factory=config))
    for config, group in CONFIG_FIELDS.items()])
AgentConfigGroups.__module__ = __name__  # where pickle (spawned sweep workers) finds it


@dataclass
class Schedule:
    """How long a run trains and how it is evaluated (docs/method.md §5: the paper's schedule by
    default), declared once for every CLI that trains (run, sweep, tune)."""

    iterations: int | None = None
    """Iterations to run; default: the paper's (14 for reaching, 16 for the cloth task)."""
    episodes_per_iteration: int = 5
    """M, episodes per iteration (paper: 5)."""
    steps_per_episode: int = EPISODE_STEPS
    """T, steps per episode (paper: 30; the tasks truncate there)."""
    eval_episodes: int | None = None
    """Greedy evaluation episodes after each iteration; default 1 for deterministic tasks
    (one episode says everything), 10 for the others (the cloth's greedy return varies widely
    from one episode to the next; runs made before 2026-12-19 used 3). Episode k of
    iteration i has env seed seed·100003 + 1000000 + i·eval_episodes + k."""

    def __post_init__(self):
        for name in ("iterations", "episodes_per_iteration", "steps_per_episode"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.eval_episodes is not None and self.eval_episodes < 0:
            raise ValueError(f"eval_episodes must be >= 0, got {self.eval_episodes}")

    def schedule(self) -> dict:
        """The schedule's fields, to pass on to the runs a sweep or a study makes."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(Schedule)}

    @staticmethod
    def task_defaults(task: str) -> dict:
        """The defaults that depend on the task: its paper iterations and evaluation episodes."""
        from ddpp_bench.tasks import task_class  # here: the simulator loads after parsing, not for --help

        facts = task_class(task)
        return dict(iterations=facts.paper_iterations, eval_episodes=1 if facts.deterministic else 10)

    def fill_task_defaults(self, task: str) -> None:
        """Set the fields left at None to ``task``'s defaults (a schedule given whole needs no task)."""
        if self.iterations is None or self.eval_episodes is None:
            for name, value in self.task_defaults(task).items():
                if getattr(self, name) is None:
                    setattr(self, name, value)


# RunConfig.identity()'s fields besides the agent's settings and the demonstrations.
IDENTITY_FIELDS = ("task", "algo", "seed", "episodes_per_iteration", "steps_per_episode", "num_envs", "agent_obs",
                   "eval_episodes")


@dataclass
class RunConfig(Schedule, AgentConfigGroups):
    task: TaskId = "PlanarReach6-v1"
    """Task id."""
    algo: AlgoName = "duel_ddpp"
    """Agent."""
    seed: int = 0
    """Seed of the agent (init, exploration, minibatches) and of the env's episodes."""
    num_envs: int = 1
    """Envs collecting in parallel (1 = sequential, as in the paper). Must divide M; with k envs,
    an iteration is M/k rounds of k simultaneous episodes and agents update per round."""
    sim_backend: SimBackend = "auto"
    """Simulation backend: auto (GPU where CUDA is present), cpu or gpu."""
    device: TorchDevice = "auto"
    """Torch device of the agent: auto (CUDA where present), cpu or cuda."""
    population: bool = False
    """Seeds trained in lockstep (sweep --seeds-per-process > 1) take their gradient steps as one
    batch, a population learner (ddpp_bench/agents/population.py), instead of one after another.
    Its batched kernels sum in another order: a seed's numbers then differ from the per-seed
    path's in their last bits from the first step on. Every start records which path it took."""
    torch_threads: int | None = None
    """torch CPU threads; default: the cores this process may use, shared out among the
    processes of its sweep or study (a lone run takes them all). A resumed run keeps the count
    recorded when it started: the count changes a run's numbers in their last bits."""
    out_root: Path = Path("runs")
    """Runs are written to <out-root>/<task>/<algo>/seed_<seed>/."""
    resume: bool = False
    """Continue from the run folder's checkpoint (required when the folder already has one)."""
    video: bool = False
    """After training, record a greedy episode with ManiSkill's RecordEpisode under videos/."""
    allow_dirty: bool = False
    """Train into results/, the published archive, from a tree with uncommitted code (refused
    by default: a reported run names the code that made it)."""
    reference: Path | None = None
    """Reference returns (ddpp-bench reference; default: the table shipped with the
    package): the planner's plan behind the demonstrations and the planner_start_value column
    (left blank when the table has no plan for the task)."""
    protocol: ProtocolName = "paper"
    """The named condition (PROTOCOLS) that sets agent_obs and demos (and M, where it does);
    "custom": the --agent-obs, --demos.* and M given (the diagnosis experiments)."""
    agent_obs: AgentObs = "pixels"
    """What agents observe: the task's image (the paper), or "joint_angles" (reaching only; an
    MLP body replaces the CNN), which takes perception out of the problem. Set by --protocol."""
    demos: DemoConfig = field(default_factory=DemoConfig)
    """Planner demonstrations in the agent's memory (none in the paper). Set by --protocol."""

    def __post_init__(self):
        super().__post_init__()
        self.fill_task_defaults(self.task)
        check_algo(self.algo)
        check_choice(self.protocol, ProtocolName, "protocol")
        for name in ("num_envs", "torch_threads"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.torch_threads is not None and self.torch_threads > MAX_THREADS:
            raise ValueError(f"torch_threads must be at most {MAX_THREADS}, got {self.torch_threads}")
        for name in ("episodes_per_iteration", "eval_episodes"):  # a run's episode seeds stay its own
            if self.iterations * getattr(self, name) > SEED_STRIDE:
                raise ValueError(f"iterations x {name} = {self.iterations} x {getattr(self, name)} is above "
                                 f"{SEED_STRIDE}, the episode seeds each run has to itself (SEED_STRIDE)")
        if not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"seed must be in [0, {MAX_SEED}] (the largest whose episode seeds numpy's RandomState, "
                             f"ManiSkill's, takes), got {self.seed}")
        if self.protocol != "custom":
            self._apply_protocol(PROTOCOLS[self.protocol])
        n_step = getattr(self.agent_config(), "n_step", 1)
        if n_step > self.steps_per_episode:  # an episode would end before its first n-step transition
            raise ValueError(f"{self.agent_config_field}.n_step={n_step} is above steps_per_episode="
                             f"{self.steps_per_episode}: no transition would ever reach the memory")
        if self.episodes_per_iteration % self.num_envs:
            raise ValueError(f"num_envs={self.num_envs} must divide episodes_per_iteration="
                             f"{self.episodes_per_iteration}")

    def _apply_protocol(self, preset: Protocol) -> None:
        """Set what the named protocol sets, refusing other values than its own given alongside."""
        if (self.agent_obs, self.demos) not in ((preset.agent_obs, preset.demos), ("pixels", DemoConfig())):
            raise ValueError(f"protocol {self.protocol!r} sets agent_obs={preset.agent_obs!r} and demos="
                             f"{preset.demos}; pass --protocol custom to choose them yourself")
        self.agent_obs, self.demos = preset.agent_obs, dataclasses.replace(preset.demos)
        if preset.episodes_per_iteration is not None:
            if self.episodes_per_iteration not in (Schedule().episodes_per_iteration, preset.episodes_per_iteration):
                raise ValueError(f"protocol {self.protocol!r} sets episodes_per_iteration="
                                 f"{preset.episodes_per_iteration}; pass --protocol custom to choose it yourself")
            self.episodes_per_iteration = preset.episodes_per_iteration

    @property
    def run_subdir(self) -> Path:
        """The run folder relative to out_root."""
        return Path(self.task) / self.algo / f"seed_{self.seed}"

    @property
    def run_dir(self) -> Path:
        return self.out_root / self.run_subdir

    @property
    def agent_config_field(self) -> str:
        """The field (and CLI group) holding the algorithm's settings: ddpp, dqn, ..."""
        return CONFIG_FIELDS[config_type(self.algo)]

    def agent_config(self):
        return getattr(self, self.agent_config_field)

    def identity(self) -> dict:
        """Settings that must match for a checkpoint to be resumed into this run."""
        return ({k: getattr(self, k) for k in IDENTITY_FIELDS} | {"agent": dataclasses.asdict(self.agent_config())}
                | {"demos": dataclasses.asdict(self.demos)})


@dataclass
class RayConfig:
    """Options of --backend ray."""

    ray_address: str | None = None
    """Ray cluster to run on: 'auto' (the cluster this machine joined with `ray start`) or the
    head's HOST:PORT; default: start a local cluster of --workers CPUs."""
    ray_shared_out_root: bool = False
    """--out-root is on storage that every node mounts at the same path (NFS, ...): runs write
    their folders there directly. Default: each run trains in a scratch folder on its node and
    sends its files to the driver, which writes them into --out-root, after every iteration."""
    ray_max_retries: int = 3
    """Times Ray reruns a run whose worker process or node died; the rerun resumes from the
    run's last checkpoint."""
    ray_gpus_per_run: float | None = None
    """GPUs each job asks for (fractions share a GPU); default: 1 where the cluster has GPUs,
    else 0. Jobs without a GPU simulate and learn on the CPU."""
