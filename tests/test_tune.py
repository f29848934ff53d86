"""The Optuna tuner: search spaces, tiny studies, resuming killed and interrupted trials."""

import dataclasses
import json
import shlex
from pathlib import Path

import optuna
import pytest
import tyro

import ddpp_bench.training as training_module
from ddpp_bench.agents import REGISTRY, DQNConfig, config_type
from ddpp_bench.io import exclusive_lock, read_csv
from ddpp_bench.training import RunDiverged
from ddpp_bench.sweep import SweepConfig
from ddpp_bench.tune import (Choice, FloatRange, IntRange, TuneConfig, best_sweep_flags, run_score, search_space,
                             tune)

# 1 iteration of 2 episodes x 10 steps per run (see tests/test_run.py's TINY); the DQN family's
# tuned settings keep a tiny run tiny (DDPP's max_steps would not).
TINY = dict(task="PlanarReach6-v1", algo="dqn", seeds="100", iterations=1, objective_iterations=1,
            episodes_per_iteration=2, steps_per_episode=10, dqn=DQNConfig(learning_starts=8, batch_size=8))


def tiny(tmp_path: Path, **kw) -> TuneConfig:
    return TuneConfig(**(TINY | dict(out_root=tmp_path) | kw))


def load(cfg: TuneConfig) -> optuna.Study:
    return optuna.load_study(study_name=cfg.study_name, storage=f"sqlite:///{cfg.db_path}")


def snapshot(folder: Path) -> dict[str, tuple[int, bytes]]:
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(folder.rglob("*"))
            if p.is_file()}


def in_space(value, param) -> bool:
    if isinstance(param, Choice):
        return value in param.options
    return param.low <= value <= param.high and (not isinstance(param, IntRange) or isinstance(value, int))


@pytest.mark.parametrize("algo", list(REGISTRY))
def test_search_spaces_sample_valid_configs(algo, tmp_path):
    space = search_space(algo)
    cls = config_type(algo)
    assert {"lr", "gamma"} <= set(space) <= {f.name for f in dataclasses.fields(cls)}
    assert all(in_space(getattr(cls(), name), param) for name, param in space.items()), "defaults (trial 0) outside"
    cfg = TuneConfig(algo=algo, out_root=tmp_path)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(30):
        trial = study.ask()
        params = {name: param.suggest(trial, name) for name, param in space.items()}
        agent = cfg.agent_config(params)  # the config dataclass validates every field
        assert isinstance(agent, cls) and all(getattr(agent, k) == v for k, v in params.items())
        assert all(in_space(v, space[k]) for k, v in params.items())
        runs = cfg.run_configs(params, "trial_0")
        assert [r.seed for r in runs] == [100, 101] and runs[0].agent_config() == agent
    # the flags of a trial give ddpp_bench.sweep exactly the trial's agent config
    sweep = tyro.cli(SweepConfig, args=shlex.split(cfg.sweep_flags(params)))
    assert sweep.algos == [algo] and getattr(sweep, cfg.config_group) == agent
    demos = dataclasses.replace(cfg, protocol="planner_demos")
    assert tyro.cli(SweepConfig, args=shlex.split(demos.sweep_flags(params))).protocol == "planner_demos"
    assert "--protocol" not in demos.sweep_flags(params, with_protocol=False)


def test_tiny_study_writes_db_and_csv_and_resumes_without_touching_finished_trials(tmp_path):
    cfg = tiny(tmp_path, trials=1)
    tune(cfg)
    trial_0 = tmp_path / "PlanarReach6-v1_dqn" / "trial_0"
    run_dir = trial_0 / "PlanarReach6-v1" / "dqn" / "seed_100"
    assert cfg.db_path.exists() and (run_dir / "metrics.csv").exists()
    before = snapshot(trial_0)

    tune(tiny(tmp_path, trials=2))  # "killed" after trial 0, run again with the full budget
    study = load(cfg)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 2
    assert snapshot(trial_0) == before, "the finished trial's run folder was touched"
    assert study.trials[0].params == {name: getattr(DQNConfig(), name) for name in search_space("dqn")}
    assert study.trials[1].params != study.trials[0].params
    rows = read_csv(cfg.trials_csv)
    assert [(r["number"], r["state"], r["run_folder"]) for r in rows] == [("0", "COMPLETE", "trial_0"),
                                                                         ("1", "COMPLETE", "trial_1")]
    # the objective: the run's mean greedy return over its last iteration(s), averaged over seeds
    run = cfg.run_configs(study.trials[0].params, "trial_0")[0]
    assert study.trials[0].value == pytest.approx(float(read_csv(run_dir / "metrics.csv")[-1]["greedy_return"]))
    assert float(rows[0]["value"]) == pytest.approx(run_score(run, 1))
    best = max(rows, key=lambda r: float(r["value"]))
    best_cfg = TuneConfig(task="PlanarReach6-v1", algo="dqn", out_root=tmp_path)  # --trials is not consulted
    assert best_sweep_flags(best_cfg) == best["sweep_flags"]

    tune(tiny(tmp_path, trials=2))  # nothing left to do
    assert len(load(cfg).trials) == 2
    load(cfg).set_user_attr("target_trials", 3)  # as a tuning run for 3 trials leaves it when killed
    with pytest.raises(SystemExit, match="2 of its 3 trials finished"):
        best_sweep_flags(best_cfg)
    with pytest.raises(SystemExit, match="other settings .*seeds differ"):
        tune(tiny(tmp_path, trials=3, seeds="100-101"))


def test_a_resumed_study_draws_settings_it_has_not_run(tmp_path):
    """Resumed in its random startup phase, a study seeded as at its start would draw its first
    random trial again."""
    tune(tiny(tmp_path, trials=2))  # trial 0: the defaults; trial 1: the first random draw
    tune(tiny(tmp_path, trials=3))
    params = [t.params for t in load(tiny(tmp_path)).trials]
    assert len(params) == 3 and params[2] not in params[:2]


@pytest.mark.parametrize("interruption", [RuntimeError, SystemExit], ids=["crash", "kill"])
def test_trial_interrupted_after_its_first_run_continues_with_its_parameters(tmp_path, monkeypatch, interruption):
    """A crash leaves the trial FAIL; a killed process (simulated by a SystemExit, which Optuna
    does not catch) leaves it RUNNING. Either way the rerun continues it in its run folder."""
    cfg = tiny(tmp_path, trials=1, seeds="100-101")
    real_train = training_module.train

    def train_once_then_stop(run, progress):
        real_train(run, progress)
        raise interruption("stopped after the first run")

    monkeypatch.setattr(training_module, "train", train_once_then_stop)
    with pytest.raises(interruption):
        tune(cfg)
    runs = tmp_path / "PlanarReach6-v1_dqn" / "trial_0" / "PlanarReach6-v1" / "dqn"
    assert (runs / "seed_100" / "metrics.csv").exists() and not (runs / "seed_101").exists()
    first_run = snapshot(runs / "seed_100")
    interrupted = load(cfg).trials[0]
    assert interrupted.state == (optuna.trial.TrialState.FAIL if interruption is RuntimeError
                                 else optuna.trial.TrialState.RUNNING)

    monkeypatch.setattr(training_module, "train", real_train)
    tune(cfg)
    failed, resumed = load(cfg).trials
    assert failed.state == optuna.trial.TrialState.FAIL and resumed.state == optuna.trial.TrialState.COMPLETE
    assert resumed.params == interrupted.params
    assert resumed.user_attrs["run_folder"] == "trial_0" and resumed.user_attrs["continues_trial"] == 0
    assert snapshot(runs / "seed_100") == first_run, "the finished seed was trained again"
    assert (runs / "seed_101" / "metrics.csv").exists()
    assert not (tmp_path / "PlanarReach6-v1_dqn" / "trial_1").exists()
    assert set(resumed.user_attrs) >= {"score_seed_100", "score_seed_101"}
    assert [r["state"] for r in read_csv(cfg.trials_csv)] == ["FAIL", "COMPLETE"]


def test_diverged_trial_is_pruned_and_counts(tmp_path, monkeypatch):
    def diverge(run, progress):
        raise RunDiverged("diverged in iteration 1: loss is nan", [run.run_dir])

    monkeypatch.setattr(training_module, "train", diverge)
    cfg = tiny(tmp_path, trials=1)
    tune(cfg)
    (trial,) = load(cfg).trials
    assert trial.state == optuna.trial.TrialState.PRUNED and "loss is nan" in trial.user_attrs["diverged"]
    assert read_csv(cfg.trials_csv)[0]["diverged"].startswith("diverged in iteration 1")
    tune(cfg)  # a pruned trial is finished: nothing to rerun
    assert len(load(cfg).trials) == 1
    with pytest.raises(SystemExit, match="no complete trial"):
        best_sweep_flags(cfg)


def trial_values(cfg: TuneConfig) -> list[tuple]:
    return [(t.state, t.params, t.value, {k: v for k, v in t.user_attrs.items() if k.startswith("score")})
            for t in load(cfg).trials]


def test_trials_trained_together_score_as_trained_one_at_a_time(tmp_path):
    """The lockstep of per-seed learners is bit for bit what each run does alone, and the random
    startup trials draw the same settings asked for in a batch."""
    alone = tiny(tmp_path / "alone", trials=3, seeds="100-101")
    together = tiny(tmp_path / "together", trials=3, seeds="100-101", trials_per_process=2)
    tune(alone)
    tune(together)
    assert trial_values(together) == trial_values(alone)
    for number, trials in ((0, 4), (1, 4), (2, 2)):  # a batch of 2 trials x 2 seeds, then the last trial
        record = json.loads((tmp_path / "together" / "PlanarReach6-v1_dqn" / f"trial_{number}" / "PlanarReach6-v1" / "dqn"
                             / "seed_101" / "config.json").read_text())
        assert record["starts"][-1]["lockstep"]["seeds"] == trials
    assert [r["state"] for r in read_csv(together.trials_csv)] == ["COMPLETE"] * 3


def test_a_diverged_run_prunes_its_trial_and_the_batch_goes_on(tmp_path, monkeypatch):
    """Trial 1 diverges in iteration 2; trial 0 goes on from iteration 1 and scores as alone."""
    from ddpp_bench.agents.base import DivergenceError
    from ddpp_bench.agents.dqn import DQNAgent

    tune(tiny(tmp_path / "alone", trials=1, seeds="100-101", iterations=2))
    default_lr = DQNConfig().lr

    def other_settings_diverge_in_iteration_2(agent):
        if agent.config.lr != default_lr and agent.env_steps > 20:  # 2 episodes x 10 steps an iteration
            raise DivergenceError("loss is nan")

    monkeypatch.setattr(DQNAgent, "check_finite", other_settings_diverge_in_iteration_2)
    cfg = tiny(tmp_path / "together", trials=2, seeds="100-101", iterations=2, trials_per_process=2)
    tune(cfg)
    first, second = load(cfg).trials
    assert first.state == optuna.trial.TrialState.COMPLETE and second.state == optuna.trial.TrialState.PRUNED
    assert second.user_attrs["diverged"].startswith("diverged in iteration 2: loss is nan")
    assert trial_values(cfg)[0] == trial_values(tiny(tmp_path / "alone"))[0]
    pruned = tmp_path / "together" / "PlanarReach6-v1_dqn" / "trial_1" / "PlanarReach6-v1" / "dqn"
    assert [len(read_csv(pruned / f"seed_{s}" / "metrics.csv")) for s in (100, 101)] == [1, 1]


def test_a_crashed_batch_fails_its_trials_and_the_next_start_continues_them(tmp_path, monkeypatch):
    def crash(cfgs, progress):
        raise RuntimeError("crashed")

    cfg = tiny(tmp_path, trials=2, trials_per_process=2)
    monkeypatch.setattr(training_module, "train_seeds", crash)
    with pytest.raises(RuntimeError, match="crashed"):
        tune(cfg)
    assert [t.state for t in load(cfg).trials] == [optuna.trial.TrialState.FAIL] * 2
    monkeypatch.undo()
    tune(cfg)
    failed_0, failed_1, resumed_0, resumed_1 = load(cfg).trials
    assert [t.state for t in (resumed_0, resumed_1)] == [optuna.trial.TrialState.COMPLETE] * 2
    assert [(t.params, t.user_attrs["run_folder"]) for t in (resumed_0, resumed_1)] == \
        [(t.params, f"trial_{t.number}") for t in (failed_0, failed_1)]


def test_trials_trained_as_a_population(tmp_path):
    cfg = tiny(tmp_path, trials=2, trials_per_process=2, population=True)
    tune(cfg)
    assert [t.state for t in load(cfg).trials] == [optuna.trial.TrialState.COMPLETE] * 2
    record = json.loads((tmp_path / "PlanarReach6-v1_dqn" / "trial_1" / "PlanarReach6-v1" / "dqn" / "seed_100"
                         / "config.json").read_text())
    assert record["starts"][-1]["lockstep"] == dict(seeds=2, index=1, population=True)


def test_one_process_per_study(tmp_path):
    cfg = tiny(tmp_path)
    with exclusive_lock(tmp_path / f"{cfg.study_name}.lock", "a test"):
        with pytest.raises(SystemExit, match="another process is tuning this study"):
            tune(cfg)


@pytest.mark.parametrize("kw, match", [
    (dict(seeds="0-1"), "tuning seeds must be >= 100"),
    (dict(algo="ppo"), "unknown algo 'ppo'"),
    (dict(task="Nope-v0"), "unknown task 'Nope-v0'"),
    (dict(dqn=DQNConfig(lr=1e-3)), "--dqn.lr is tuned"),
    (dict(objective_iterations=2), r"objective_iterations must be in \[1, iterations=1\]"),
    (dict(study="../elsewhere"), "plain file name"),
    (dict(trials=0), "trials must be >= 1"),
    (dict(trials_per_process=2, workers=2), "give it with workers=1, not 2"),
    (dict(population=True, workers=2), "population trains its runs in this process"),
    (dict(algo="bootstrapped_dqn", trials_per_process=2, population=True),
     "bootstrapped_dqn must agree in prior_scale, which is tuned"),
])
def test_bad_tune_settings(tmp_path, kw, match):
    with pytest.raises(ValueError, match=match):
        tiny(tmp_path, **kw)


def test_cli_and_defaults(tmp_path):
    cfg = tyro.cli(TuneConfig, args=["--task", "FlipCloth-v0", "--algo", "mdqn", "--trials", "6",
                                     "--mdqn.batch-size", "16", "--out-root", str(tmp_path)])
    assert cfg.iterations is None  # the task's default, resolved when the study trains: --best needs no simulator
    cfg.resolve_schedule()
    assert (cfg.study_name, cfg.iterations, cfg.seed_list, cfg.objective_iterations) == ("FlipCloth-v0_mdqn", 16,
                                                                                         [100, 101], 5)
    with pytest.raises(ValueError, match="objective_iterations must be in"):
        TuneConfig(iterations=3, objective_iterations=4)
    assert cfg.db_path == tmp_path / "FlipCloth-v0_mdqn.db" and cfg.fixed_agent_config.batch_size == 16
    assert isinstance(search_space("duel_ddpp")["eta"], FloatRange)
    demos = tyro.cli(TuneConfig, args=["--algo", "ddpp", "--protocol", "planner_demos", "--out-root", str(tmp_path)])
    assert demos.db_path == tmp_path / "PlanarReach6-v1_planner_demos_ddpp.db"
    with pytest.raises(SystemExit, match="no study"):
        best_sweep_flags(cfg)


def test_best_settings_of_a_demos_study_leave_the_protocol_to_the_sweep(tmp_path):
    cfg = tiny(tmp_path, trials=1, protocol="planner_demos")
    tune(cfg)
    (row,) = read_csv(cfg.trials_csv)
    assert "--protocol planner_demos" in row["sweep_flags"]  # the trial, reproduced
    flags = best_sweep_flags(TuneConfig(task="PlanarReach6-v1", algo="dqn", protocol="planner_demos", out_root=tmp_path))
    assert flags == row["sweep_flags"].replace(" --protocol planner_demos", "") and "--protocol" not in flags
