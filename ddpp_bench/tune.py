"""Hyperparameter tuning with Optuna's TPE: one study per (task, algo), the same budget for all.

``python -m ddpp_bench.tune --task PlanarReach6-v1 --algo ddpp --trials 12``

A trial samples its algorithm's search space (``SEARCH_SPACES``, documented in docs/tuning.md),
trains one run per tuning seed with the paper's sample budget, and scores each run by its mean
greedy return over the last ``objective_iterations`` iterations (less noisy than the last one
alone); the trial's objective, maximized, is the mean over its seeds. Tuning seeds are 100 and
up: the reported seeds (0-9) never enter tuning. Trial 0 is the config defaults, so every study
starts from the settings used so far.

Files of study S (default ``<task>_<algo>``) under ``--out-root`` (runs/tuning):

- ``S.db``: the Optuna study (SQLite);
- ``S/trial_<k>/<task>/<algo>/seed_<s>/``: trial k's runs (ddpp_bench.run's folders);
- ``S_trials.csv``: every trial with its parameters, score and the ddpp_bench.sweep flags that
  reproduce it, rewritten atomically after every trial (every batch of trials trained together).

Resume: run the same command again. A lock file admits one tuning process per study, so a trial
found RUNNING in the database at start belongs to a process that died: it is marked FAIL, and
each failed trial whose run folder no other trial has finished (or is queued to finish) is
queued again with the same parameters and the same run folder. Its finished seeds are read back
and its interrupted run continues from its checkpoint, so nothing is retrained. (Optuna's
heartbeat retry would only fail a dead trial after a grace period, sampling new trials until
then.) With ``--trials-per-process K`` the study asks for K trials at a time and trains them in
one lockstep (``train_trials``). ``--trials N`` is the number of finished trials the study ends
with: complete ones, and pruned ones, which are trials with a diverged run (TPE ranks them below
every complete trial).
"""

from __future__ import annotations

import dataclasses
import re
import statistics
from dataclasses import dataclass
from itertools import repeat
from pathlib import Path
from typing import Literal

import optuna
import sqlalchemy
import tyro
from optuna.trial import FrozenTrial, TrialState

from ddpp_bench.agents import (AgentConfig, AlgoName, AugDDPPConfig, BootstrappedDDPPConfig, BootstrappedDDPPRNDConfig,
                               BootstrappedDQNConfig, BootstrappedDQNRNDConfig, DDPPConfig, DQNConfig, DrQConfig,
                               MDQNConfig, config_type)
from ddpp_bench.config import CONFIG_FIELDS, AgentConfigGroups, RunConfig, Schedule
from ddpp_bench.io import atomic_write_csv, exclusive_lock, read_csv
from ddpp_bench.run_record import check_reportable, with_threads
from ddpp_bench.config import parse_seeds
from ddpp_bench.sweep import worker_pool
from ddpp_bench.choices import TaskId, check_choice
from ddpp_bench.cli import command

FIRST_TUNING_SEED = 100  # seeds below are reported ones (0-9) or kept for them


@dataclass(frozen=True)
class FloatRange:
    """A float from [low, high]; log-uniform with ``log`` (for scales such as learning rates)."""

    low: float
    high: float
    log: bool = False

    def suggest(self, trial: optuna.Trial, name: str) -> float:
        return trial.suggest_float(name, self.low, self.high, log=self.log)


@dataclass(frozen=True)
class IntRange:
    """An integer from [low, high]; log-uniform with ``log``."""

    low: int
    high: int
    log: bool = False

    def suggest(self, trial: optuna.Trial, name: str) -> int:
        return trial.suggest_int(name, self.low, self.high, log=self.log)


@dataclass(frozen=True)
class Choice:
    """One of a few values (a budget on a coarse grid)."""

    options: tuple[int | float, ...]

    def suggest(self, trial: optuna.Trial, name: str) -> int | float:
        return trial.suggest_categorical(name, self.options)


Param = FloatRange | IntRange | Choice

# Every key is a field of the algorithm's config dataclass; the fields not named stay at the
# config defaults (or at the --ddpp.* / --dqn.* / --mdqn.* values given to the tuner).
SHARED_SPACE: dict[str, Param] = {
    "lr": FloatRange(5e-5, 2e-3, log=True),
    "gamma": FloatRange(0.8, 0.99),
}
REPLAY_SPACE: dict[str, Param] = SHARED_SPACE | {
    "target_update_interval": Choice((25, 50, 100, 200, 400)),  # C, in gradient steps
    "epsilon_end": FloatRange(0.01, 0.2, log=True),
    "exploration_steps": IntRange(150, 2100, log=True),  # ε decays 1 -> epsilon_end over these samples
    "replay_ratio": Choice((0.5, 1.0, 2.0)),  # gradient steps per sample
}
SEARCH_SPACES: dict[type[AgentConfig], dict[str, Param]] = {
    DDPPConfig: SHARED_SPACE | {
        "eta": FloatRange(0.1, 10.0, log=True),
        # N (DPP steps per episode) and each DPP step's gradient-step budget, with its stopping
        # threshold. results/DIAGNOSIS.md: N = 2 and a 200-step cap cost 2x and 3.6x the gradient
        # steps and changed nothing, so the grid stops at 2 x 100 (at most 4x the default).
        "num_subproblems": Choice((1, 2)),
        "max_steps": Choice((25, 50, 100)),
        "threshold": FloatRange(1e-4, 1e-1, log=True),
    },
    DQNConfig: REPLAY_SPACE,
    MDQNConfig: REPLAY_SPACE | {
        "tau": FloatRange(0.005, 0.3, log=True),
        "alpha": FloatRange(0.5, 1.0),
    },
    # DrQ's own knobs: its target period starts at 1 (DrQ's), n of the n-step return.
    DrQConfig: SHARED_SPACE | {
        "target_update_interval": Choice((1, 25, 100)),
        "epsilon_end": REPLAY_SPACE["epsilon_end"],
        "exploration_steps": IntRange(100, 2100, log=True),  # DrQ(ε)'s scaled default is 139
        "replay_ratio": REPLAY_SPACE["replay_ratio"],
        "n_step": Choice((1, 2, 3, 5)),
    },
}
# The control of DrQ's augmentation tunes as Duel DDPP does, so only the augmentation differs.
SEARCH_SPACES[AugDDPPConfig] = SEARCH_SPACES[DDPPConfig]
# The ensembles tune their base agent's settings and the ensemble's (K = 10 heads fixed: the
# head count sets the compute); the sampled head explores, so bootstrapped DQN keeps ε = 0.
ENSEMBLE_SPACE: dict[str, Param] = {
    "prior_scale": FloatRange(1.0, 30.0, log=True),
    "mask_prob": Choice((0.5, 1.0)),
}
RND_SPACE: dict[str, Param] = {"rnd_weight": FloatRange(0.01, 1.0, log=True)}
SEARCH_SPACES[BootstrappedDDPPConfig] = SEARCH_SPACES[DDPPConfig] | ENSEMBLE_SPACE
SEARCH_SPACES[BootstrappedDQNConfig] = {k: v for k, v in REPLAY_SPACE.items()
                                        if k not in ("epsilon_end", "exploration_steps")} | ENSEMBLE_SPACE
SEARCH_SPACES[BootstrappedDDPPRNDConfig] = SEARCH_SPACES[BootstrappedDDPPConfig] | RND_SPACE
SEARCH_SPACES[BootstrappedDQNRNDConfig] = SEARCH_SPACES[BootstrappedDQNConfig] | RND_SPACE


def search_space(algo: str) -> dict[str, Param]:
    return SEARCH_SPACES[config_type(algo)]


@dataclass
class TuneConfig(Schedule, AgentConfigGroups):
    """The algorithm's group (--ddpp.*, ...) holds its fixed, untuned settings."""

    task: TaskId = "PlanarReach6-v1"
    """Task to tune on (reaching: PlanarReach6-v1, whose settings PlanarReach15-v1 reuses)."""
    algo: AlgoName = "duel_ddpp"
    """Algorithm whose search space is sampled."""
    trials: int = 12
    """Finished trials the study ends with (a rerun adds only the missing ones). Give every
    algorithm the same number: >= 12 on reaching, >= 6 on the cloth (docs/tuning.md)."""
    seeds: str = "100-101"
    """Tuning seeds of every trial, a range '100-101' or a list '100,105' (all >= 100)."""
    study: str | None = None
    """Study name (default <task>_<algo>, or <task>_<protocol>_<algo> for a protocol other than
    the paper's): <out-root>/<study>.db and <out-root>/<study>/."""
    out_root: Path = Path("runs/tuning")
    allow_dirty: bool = False
    """Train into results/, the published archive, from a tree with uncommitted code (see ddpp_bench.run)."""
    objective_iterations: int = 5
    """A run's score: its mean greedy return over this many last iterations."""
    workers: int = 1
    """Seeds of a trial trained at once, in worker processes (one torch thread each)."""
    trials_per_process: int = 1
    """Trials trained together, each with its seeds, in one lockstep in this process (the way to
    fill a GPU's batch). Optuna is asked for that many at once, and TPE counts the unfinished ones
    as the worst so far (its constant liar), so that a batch does not sample one spot twice.
    Needs --workers 1."""
    population: bool = False
    """A trial's seeds (and the trials trained together) train in one lockstep and learn as one
    population (ddpp_bench.run --population; each run's record names the path, the study does
    not); trials trained together then need a search space of settings a member may hold on its
    own (agents/population.py). Needs --workers 1."""
    sampler_seed: int = 0
    """Seed of the TPE sampler (plus the number of trials the study has, when it resumes)."""
    startup_trials: int = 5
    """Trials sampled at random before TPE models the results (trial 0, the defaults, included)."""
    best: bool = False
    """Print the best trial's settings as ddpp_bench.sweep flags, without the protocol, and exit
    (trains nothing); refused while the study has fewer finished trials than its last tuning
    run asked for."""
    protocol: Literal["paper", "planner_demos"] = "paper"
    """The protocol the settings are tuned for (ddpp_bench.config.PROTOCOLS; docs/tuning.md says
    which one the reported settings come from)."""

    def __post_init__(self):
        super().__post_init__()
        check_choice(self.task, TaskId, "task")
        config_type(self.algo)  # raises on an unknown algo
        for name in ("trials", "workers", "trials_per_process"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if (self.trials_per_process > 1 or self.population) and self.workers > 1:
            what = "population" if self.trials_per_process == 1 else f"trials_per_process={self.trials_per_process}"
            raise ValueError(f"{what} trains its runs in this process; give it with workers=1, not {self.workers}")
        if self.population and self.trials_per_process > 1:
            from ddpp_bench.agents import agent_class
            from ddpp_bench.agents.population import members_agree_in

            shared = [name for name in search_space(self.algo) if members_agree_in(agent_class(self.algo), name)]
            if shared:
                raise ValueError(f"population members of {self.algo} must agree in {', '.join(shared)}, which "
                                 f"{'is' if len(shared) == 1 else 'are'} tuned: train its trials together "
                                 "without population, or one at a time")
        if self.iterations is not None:
            self._check_objective()
        if self.objective_iterations < 1:
            raise ValueError(f"objective_iterations must be >= 1, got {self.objective_iterations}")
        if self.startup_trials < 0:
            raise ValueError(f"startup_trials must be >= 0, got {self.startup_trials}")
        if not 0 <= self.sampler_seed < 2**32 - 10**6:  # numpy's range, less the trials it is offset by
            raise ValueError(f"sampler_seed must be in [0, 2**32 - 1e6), got {self.sampler_seed}")
        low = [s for s in self.seed_list if s < FIRST_TUNING_SEED]
        if low:
            raise ValueError(f"tuning seeds must be >= {FIRST_TUNING_SEED} (lower ones are kept for "
                             f"reported runs), got {low}")
        if not re.fullmatch(r"[A-Za-z0-9._-]+", self.study_name):
            raise ValueError(f"study name {self.study_name!r} must be a plain file name (letters, digits, . _ -)")
        defaults = type(self.fixed_agent_config)()
        for name, param in search_space(self.algo).items():
            if getattr(self.fixed_agent_config, name) != getattr(defaults, name):
                raise ValueError(f"--{self.config_group}.{name.replace('_', '-')} is tuned ({param}); "
                                 "leave it out, or change the search space in ddpp_bench/tune.py")

    def _check_objective(self) -> None:
        if not 1 <= self.objective_iterations <= self.iterations:
            raise ValueError(f"objective_iterations must be in [1, iterations={self.iterations}], "
                             f"got {self.objective_iterations}")

    def resolve_schedule(self) -> None:
        """The task's defaults for what the schedule leaves open (this loads the simulator, which
        only a study that trains needs: --best reads the study's own settings)."""
        self.fill_task_defaults(self.task)
        try:
            self._check_objective()
        except ValueError as err:  # the task's own iterations are known only now
            raise SystemExit(str(err)) from None

    @property
    def seed_list(self) -> list[int]:
        return parse_seeds(self.seeds)

    @property
    def study_name(self) -> str:
        if self.study is not None:  # "" is refused as a name, not read as the default
            return self.study
        return f"{self.task}_{self.algo}" if self.protocol == "paper" else f"{self.task}_{self.protocol}_{self.algo}"

    @property
    def config_group(self) -> str:
        """The RunConfig field (and CLI group) of the algorithm's config: ddpp, dqn or mdqn."""
        return CONFIG_FIELDS[config_type(self.algo)]

    @property
    def fixed_agent_config(self) -> AgentConfig:
        return getattr(self, self.config_group)

    @property
    def db_path(self) -> Path:
        return self.out_root / f"{self.study_name}.db"

    @property
    def trials_csv(self) -> Path:
        return self.out_root / f"{self.study_name}_trials.csv"

    def settings(self) -> dict:
        """What must not change while a study goes on (a resumed study is checked against it)."""
        self.resolve_schedule()
        return dict(task=self.task, algo=self.algo, seeds=self.seed_list, **self.schedule(),
                    objective_iterations=self.objective_iterations, protocol=self.protocol,
                    fixed_agent_config=dataclasses.asdict(self.fixed_agent_config),
                    search_space={name: repr(p) for name, p in search_space(self.algo).items()})

    def agent_config(self, params: dict) -> AgentConfig:
        return dataclasses.replace(self.fixed_agent_config, **params)

    def run_configs(self, params: dict, folder: str) -> list[RunConfig]:
        """The runs of a trial with ``params``, one per tuning seed, in its run folder."""
        self.resolve_schedule()
        return [with_threads(RunConfig(task=self.task, algo=self.algo, seed=seed, **self.schedule(),
                                       sim_backend="cpu" if self.workers > 1 else "auto", protocol=self.protocol,
                                       out_root=self.out_root / self.study_name / folder, resume=True,
                                       population=self.population,
                                       allow_dirty=self.allow_dirty, **{self.config_group: self.agent_config(params)}),
                             self.workers)
                for seed in self.seed_list]

    def sweep_flags(self, params: dict, with_protocol: bool = True) -> str:
        """ddpp_bench.sweep flags that train with the trial's settings: every field of the agent
        config that differs from its default, and the algo (DDPP and Duel DDPP share --ddpp.*);
        ``with_protocol`` adds the study's protocol, so that the flags reproduce the trial."""
        agent, defaults = self.agent_config(params), type(self.fixed_agent_config)()
        flags = [f"--algos {self.algo}"]
        if with_protocol and self.protocol != "paper":
            flags.append(f"--protocol {self.protocol}")
        for f in dataclasses.fields(agent):
            value, name = getattr(agent, f.name), f"--{self.config_group}.{f.name.replace('_', '-')}"
            if value == getattr(defaults, f.name):
                continue
            if isinstance(value, bool):
                flags.append(name if value else f"--{self.config_group}.no-{f.name.replace('_', '-')}")
            else:
                flags.append(f"{name} {value}")  # str(float) is its shortest exact repr
        return " ".join(flags)


def run_score(run: RunConfig, last: int) -> float:
    """A finished run's mean greedy return over its last ``last`` iterations."""
    rows = read_csv(run.run_dir / "metrics.csv")
    return statistics.mean(float(r["greedy_return"]) for r in rows[-last:])


def train_runs(runs: list[RunConfig], workers: int) -> None:
    """Train (or resume) the runs not finished yet; ``workers`` > 1 trains them in parallel
    processes. Finished ones are skipped: a committed run folder has no checkpoint to reload."""
    from ddpp_bench.run_folder import finished_iterations  # here: --best loads no torch or simulator
    from ddpp_bench.training import train

    todo = [run for run in runs if finished_iterations(run.run_dir) < run.iterations]
    if workers == 1 or len(todo) <= 1:
        for run in todo:
            train(run, progress=False)
        return
    with worker_pool(min(workers, len(todo))) as pool:
        list(pool.map(train, todo, repeat(False)))  # re-raises a run's exception here


def run_folder(trial: FrozenTrial | optuna.Trial) -> str:
    """A trial's run folder: its own, or that of the interrupted trial it continues."""
    return trial.user_attrs.get("run_folder", f"trial_{trial.number}")


def train_trials(runs: dict[int, list[RunConfig]], cfg: TuneConfig) -> dict[int, str]:
    """Train (or resume) the unfinished runs of the trials ``runs`` (by trial number); returns
    the message of each trial with a diverged run. One trial at a time (its seeds in ``workers``
    processes), or with trials_per_process > 1 or a population all in one lockstep (one per
    iteration they resume at): a diverged run ends its trial, and the others go on from the
    iteration it diverged in."""
    from ddpp_bench import training
    from ddpp_bench.run_folder import finished_iterations

    diverged = {}
    if cfg.trials_per_process == 1 and not cfg.population:
        for number, trial_runs in runs.items():
            try:
                train_runs(trial_runs, cfg.workers)
            except training.RunDiverged as err:
                diverged[number] = str(err)
        return diverged
    owner = {run.run_dir: number for number, trial_runs in runs.items() for run in trial_runs}
    while True:
        done = {run.run_dir: finished_iterations(run.run_dir) for number, trial_runs in runs.items()
                if number not in diverged for run in trial_runs}
        todo = [run for trial_runs in runs.values() for run in trial_runs
                if run.run_dir in done and done[run.run_dir] < run.iterations]
        if not todo:
            return diverged
        start = min(done[run.run_dir] for run in todo)
        try:
            training.train_seeds([run for run in todo if done[run.run_dir] == start], progress=False)
        except training.RunDiverged as err:
            for run_dir in err.run_dirs:
                diverged[owner[run_dir]] = str(err)


def run_trials(study: optuna.Study, cfg: TuneConfig, n: int) -> None:
    """Ask the study for ``n`` trials, trials_per_process at a time; train each batch's runs and
    tell each trial its objective (the mean of its seeds' run_score), or pruned where a run
    diverged. As under study.optimize, a crash or Ctrl-C leaves the batch's trials FAIL and a
    killed process leaves them RUNNING: the next start continues them (recover_interrupted)."""
    space = search_space(cfg.algo)
    while n > 0:
        size = min(cfg.trials_per_process, n)
        startup_left = cfg.startup_trials - len(finished_trials(study))
        if startup_left > 0:  # TPE draws at random until startup_trials are finished: no extra random ones
            size = min(size, startup_left)
        batch = [study.ask() for _ in range(size)]
        try:
            runs = {}
            for trial in batch:
                params = {name: param.suggest(trial, name) for name, param in space.items()}
                trial.set_user_attr("run_folder", run_folder(trial))
                runs[trial.number] = cfg.run_configs(params, run_folder(trial))
            diverged = train_trials(runs, cfg)
            for trial in batch:
                if trial.number in diverged:
                    trial.set_user_attr("diverged", diverged[trial.number])
                    study.tell(trial, state=TrialState.PRUNED)
                    print(f"trial {trial.number} pruned: {diverged[trial.number]}", flush=True)
                    continue
                scores = [run_score(run, cfg.objective_iterations) for run in runs[trial.number]]
                for run, score in zip(runs[trial.number], scores):
                    trial.set_user_attr(f"score_seed_{run.seed}", score)
                study.tell(trial, statistics.mean(scores))
                print(f"trial {trial.number}: objective {statistics.mean(scores):.4f} (best: trial "
                      f"{study.best_trial.number}, {study.best_value:.4f})", flush=True)
        except (Exception, KeyboardInterrupt):
            for trial in batch:  # one told already (or being told when this came) is left as it is
                try:
                    study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
                except Exception:  # the storage itself failing: the next start fails what is left RUNNING
                    pass
            raise
        export_trials(study, cfg)
        n -= len(batch)


def open_study(cfg: TuneConfig, storage: optuna.storages.BaseStorage) -> optuna.Study:
    """Create the study, with the defaults queued as trial 0, or load it and check its settings."""
    study = optuna.create_study(study_name=cfg.study_name, storage=storage, direction="maximize", load_if_exists=True)
    # The sampler's seed moves on with the trials the study already has: seeded as at its start, a
    # resumed study would draw its random startup trials again, repeating trials it has run.
    study.sampler = optuna.samplers.TPESampler(seed=cfg.sampler_seed + len(study.trials),
                                               n_startup_trials=cfg.startup_trials,
                                               constant_liar=cfg.trials_per_process > 1)
    recorded = study.user_attrs.get("settings")
    if recorded is None:  # a new study (or one whose creator stopped before recording its settings)
        if not study.trials:
            defaults = type(cfg.fixed_agent_config)()
            study.enqueue_trial({name: getattr(defaults, name) for name in search_space(cfg.algo)})
        study.set_user_attr("settings", cfg.settings())
        return study
    # a study recorded before eval_episodes was one of its settings ran with the task's default
    recorded = {"eval_episodes": Schedule.task_defaults(cfg.task)["eval_episodes"], **recorded}
    if recorded != cfg.settings():
        differ = sorted(k for k in cfg.settings() if recorded.get(k) != cfg.settings()[k])
        raise SystemExit(f"study {cfg.study_name} ({cfg.db_path}) was made with other settings "
                         f"({', '.join(differ)} differ); resume it with its own, or name a new --study")
    return study


def recover_interrupted(study: optuna.Study, storage: optuna.storages.BaseStorage,
                        space: dict[str, Param]) -> list[int]:
    """Mark the trials left RUNNING as FAIL (their process is gone: the caller holds the study's
    lock), and queue each failed trial again, with its parameters and run folder, unless a
    finished or queued trial covers that folder. Returns the numbers of the trials continued."""
    study_id = storage.get_study_id_from_name(study.study_name)
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        storage.set_trial_state_values(storage.get_trial_id_from_study_id_trial_number(study_id, trial.number),
                                       TrialState.FAIL)
    trials = study.get_trials(deepcopy=False)
    covered = {run_folder(t) for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.WAITING)}
    continued = []
    for trial in trials:
        # A trial stopped before it had all its parameters had started no run: nothing to continue.
        if trial.state != TrialState.FAIL or run_folder(trial) in covered or set(trial.params) != set(space):
            continue
        study.enqueue_trial(trial.params, user_attrs={"run_folder": run_folder(trial), "continues_trial": trial.number})
        covered.add(run_folder(trial))
        continued.append(trial.number)
    return continued


def export_trials(study: optuna.Study, cfg: TuneConfig) -> None:
    """Write every trial of the study to ``cfg.trials_csv`` (atomically)."""
    space = search_space(cfg.algo)
    score_fields = [f"score_seed_{seed}" for seed in cfg.seed_list]
    rows = []
    for trial in study.get_trials(deepcopy=False):
        complete = set(trial.params) == set(space)
        rows.append(dict(number=trial.number, state=trial.state.name,
                         value="" if trial.value is None else trial.value, run_folder=run_folder(trial),
                         continues_trial=trial.user_attrs.get("continues_trial", ""),
                         **{k: trial.user_attrs.get(k, "") for k in score_fields},
                         **{name: trial.params.get(name, "") for name in space},
                         diverged=trial.user_attrs.get("diverged", ""),
                         started=trial.datetime_start or "", finished=trial.datetime_complete or "",
                         sweep_flags=cfg.sweep_flags(trial.params) if complete else ""))
    fields = (["number", "state", "value", "run_folder", "continues_trial"] + score_fields + list(space)
              + ["diverged", "started", "finished", "sweep_flags"])
    atomic_write_csv(cfg.trials_csv, rows, fields)


def finished_trials(study: optuna.Study) -> list[FrozenTrial]:
    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))


def open_storage(cfg: TuneConfig) -> optuna.storages.RDBStorage:
    """The study's database, or one line naming the file where it is not one."""
    try:
        return optuna.storages.RDBStorage(f"sqlite:///{cfg.db_path.resolve()}")
    except sqlalchemy.exc.SQLAlchemyError as err:
        raise SystemExit(f"{cfg.db_path} is not an Optuna study database ({type(err).__name__}: "
                         f"{getattr(err, 'orig', None) or err}); move it away, or choose another --study/--out-root") from None


def tune(cfg: TuneConfig) -> optuna.Study:
    """Run (or resume) the study until it holds ``cfg.trials`` finished trials."""
    cfg.resolve_schedule()  # every setting checked before anything runs
    check_reportable(cfg.out_root, cfg.allow_dirty)
    cfg.out_root.mkdir(parents=True, exist_ok=True)
    storage = open_storage(cfg)  # a file that is no study's refused before anything is written beside it
    with exclusive_lock(cfg.out_root / f"{cfg.study_name}.lock", "another process is tuning this study"):
        study = open_study(cfg, storage)
        continued = recover_interrupted(study, storage, search_space(cfg.algo))
        if continued:
            print(f"continuing interrupted trials {continued} with their parameters and run folders")
        study.set_user_attr("target_trials", cfg.trials)  # what --best waits for
        remaining = cfg.trials - len(finished_trials(study))
        print(f"study {cfg.study_name}: {len(finished_trials(study))} of {cfg.trials} trials finished, "
              f"{max(remaining, 0)} to run ({len(cfg.seed_list)} seeds x {cfg.iterations} iterations each)")
        try:
            if remaining > 0:
                run_trials(study, cfg, remaining)
        finally:
            export_trials(study, cfg)
    if study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        best = study.best_trial
        print(f"best: trial {best.number}, objective {best.value:.4f}; sweep flags:\n{cfg.sweep_flags(best.params)}")
    return study


def best_trial(cfg: TuneConfig) -> tuple[TuneConfig, dict]:
    """The study's settings as it was made (its task, algorithm, protocol, iterations and fixed
    agent settings) and its best trial's parameters; refused while the study has no complete
    trial, or fewer finished trials than its last tuning run asked for. Read-only: works while
    the study runs."""
    if not cfg.db_path.exists():
        raise SystemExit(f"no study {cfg.db_path}; run the tuner first")
    study = optuna.load_study(study_name=cfg.study_name, storage=open_storage(cfg))
    made = study.user_attrs["settings"]
    group = CONFIG_FIELDS[config_type(made["algo"])]
    fixed = type(getattr(cfg, group))(**made["fixed_agent_config"])
    made_cfg = dataclasses.replace(cfg, task=made["task"], algo=made["algo"], protocol=made["protocol"],
                                   iterations=made["iterations"], objective_iterations=made["objective_iterations"],
                                   **{group: fixed})
    if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        raise SystemExit(f"study {study.study_name} has no complete trial yet")
    finished, target = len(finished_trials(study)), study.user_attrs.get("target_trials", cfg.trials)
    if finished < target:
        raise SystemExit(f"study {study.study_name} has {finished} of its {target} trials finished, so its best "
                         "is not final; run the tuner again to finish it (its trials CSV has the best so far)")
    return made_cfg, study.best_trial.params


def best_agent_config(cfg: TuneConfig) -> AgentConfig:
    """The best trial's agent settings (see best_trial)."""
    made_cfg, params = best_trial(cfg)
    return made_cfg.agent_config(params)


def best_sweep_flags(cfg: TuneConfig) -> str:
    """The best trial's settings as ddpp_bench.sweep flags, with the fixed settings the study
    was made with. The protocol is left out: the reported runs use the settings under every
    protocol (docs/tuning.md), so the sweep names its own."""
    made_cfg, params = best_trial(cfg)
    return made_cfg.sweep_flags(params, with_protocol=False)


@command
def main() -> None:
    cfg = tyro.cli(TuneConfig)
    if cfg.best:
        print(best_sweep_flags(cfg))
    else:
        tune(cfg)


if __name__ == "__main__":
    main()
