"""Runner, resume, evaluation, sweep and leaderboard end to end on tiny runs."""

import csv
import dataclasses
import json
import os
import re
import shlex
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from ddpp_bench.agents import DDPPConfig, DQNConfig, DrQConfig
from ddpp_bench.config import RunConfig
from ddpp_bench.io import code_state, exclusive_lock, git_commit
from ddpp_bench.machine import machine
from ddpp_bench.evidence.leaderboard import FIELDS as LEADERBOARD_FIELDS
from ddpp_bench.evidence.leaderboard import LeaderboardConfig, build
from ddpp_bench.training import train, train_seeds
from ddpp_bench.run_folder import metric_fields
from ddpp_bench.config import parse_seeds
from ddpp_bench.sweep import SweepConfig, sweep

REPO = Path(__file__).resolve().parent.parent
# Small and quick: 2 episodes of 10 steps per iteration, few gradient steps.
TINY = dict(task="PlanarReach6-v1", episodes_per_iteration=2, steps_per_episode=10,
            dqn=DQNConfig(learning_starts=8, batch_size=8), drq=DrQConfig(learning_starts=8, batch_size=8),
            ddpp=DDPPConfig(batch_size=8, num_subproblems=1, min_steps=2, max_steps=4))


def tiny(tmp_path, **kw) -> RunConfig:
    return RunConfig(**(TINY | dict(out_root=tmp_path, sim_backend="cpu", device="cpu") | kw))


def read_rows(path: Path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]


def events(run_dir: Path, size_guidance=None) -> EventAccumulator:
    acc = EventAccumulator(str(run_dir), size_guidance=size_guidance)
    acc.Reload()
    return acc


def assert_events_match_metrics(run_dir: Path):
    """The run's TensorBoard events hold every numeric column of metrics.csv, each iteration
    exactly once, at global step = samples."""
    def number(text):
        try:
            return float(text)
        except ValueError:
            return None

    rows = read_rows(run_dir / "metrics.csv")
    numeric = [k for k in rows[0] if all(number(r[k]) is not None for r in rows)]
    acc = events(run_dir)
    assert sorted(acc.Tags()["scalars"]) == sorted(numeric)
    for name in numeric:
        assert [(e.step, e.value) for e in acc.Scalars(name)] == [
            (int(r["samples"]), pytest.approx(float(r[name]), rel=1e-6, abs=1e-6)) for r in rows], name


def test_two_iteration_run_writes_documented_files(tmp_path):
    cfg = tiny(tmp_path, algo="duel_ddpp", iterations=2)
    rows = train(cfg, progress=False)
    run_dir = tmp_path / "PlanarReach6-v1" / "duel_ddpp" / "seed_0"
    assert {p.name for p in run_dir.iterdir()} >= {"config.json", "metrics.csv", "checkpoint.pt"}
    metrics = read_rows(run_dir / "metrics.csv")
    assert list(metrics[0]) == metric_fields("PlanarReach6-v1")
    assert [int(r["iteration"]) for r in metrics] == [1, 2]
    assert [int(r["samples"]) for r in metrics] == [20, 40]
    assert int(metrics[-1]["gradient_steps"]) >= 2 * 2  # >= min_steps per sub-problem per episode
    assert len(rows) == 2
    config = json.loads((run_dir / "config.json").read_text())
    assert config["algo"] == "duel_ddpp" and config["agent_config"]["max_steps"] == 4
    assert {"torch", "mani-skill", "sapien"} <= set(config["versions"]) and config["commit"] and config["hardware"]


def test_each_start_records_its_code_and_machine_and_commit_names_the_first(tmp_path, monkeypatch):
    cfg = tiny(tmp_path, algo="dqn", iterations=1)
    train(cfg, progress=False)
    first = json.loads((cfg.run_dir / "config.json").read_text())
    (start,) = first["starts"]
    assert start["iteration"] == 0 and {k: start[k] for k in ("commit", "dirty", "diff_sha256")} == code_state()
    assert start["machine"] == first["machine"] == machine("cpu") and start["torch_threads"] == first["torch_threads"] >= 1
    assert {"cpu_isa_flags", "torch_cpu_capability", "mkl", "onednn"} <= set(first["machine"])
    # The run resumed by other code: a second start, and commit still names the first start's code.
    import ddpp_bench.run_folder as run_folder
    monkeypatch.setattr(run_folder, "code_state", lambda: {"commit": "abc1234", "dirty": True, "diff_sha256": "f" * 64})
    train(dataclasses.replace(cfg, iterations=2, resume=True), progress=False)
    second = json.loads((cfg.run_dir / "config.json").read_text())
    assert [s["iteration"] for s in second["starts"]] == [0, 1] and second["starts"][0] == start
    assert second["starts"][1]["commit"] == "abc1234" and second["starts"][1]["dirty"]
    assert second["commit"] == first["commit"]
    train(dataclasses.replace(cfg, iterations=2, resume=True), progress=False)  # finished: nothing recorded
    assert json.loads((cfg.run_dir / "config.json").read_text()) == second


def test_runs_into_the_published_archive_refuse_uncommitted_code(tmp_path, monkeypatch):
    import ddpp_bench.run_record as run_record
    from ddpp_bench.io import REPO_ROOT
    monkeypatch.setattr(run_record, "code_state", lambda: {"commit": "abc1234", "dirty": True, "diff_sha256": "f" * 64})
    archive = REPO_ROOT / "results" / "no_such_folder"
    with pytest.raises(SystemExit, match="published archive .* uncommitted changes .* --allow-dirty"):
        train(tiny(archive, algo="dqn", iterations=1), progress=False)
    with pytest.raises(SystemExit, match="uncommitted changes"):
        sweep(SweepConfig(tasks=["PlanarReach6-v1"], algos=["dqn"], seeds="0", out_root=archive, workers=1))
    assert not archive.exists()  # refused before anything was written
    run_record.check_reportable(archive, allow_dirty=True)  # told otherwise
    run_record.check_reportable(tmp_path, allow_dirty=False)  # scratch output: any code


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dqn", "ddpp", "drq"])
def test_resume_reproduces_uninterrupted_metrics(tmp_path, algo):
    full = train(tiny(tmp_path / "a", algo=algo, iterations=3), progress=False)
    train(tiny(tmp_path / "b", algo=algo, iterations=1), progress=False)  # "killed" after iteration 1
    with pytest.raises(SystemExit, match="--resume"):
        train(tiny(tmp_path / "b", algo=algo, iterations=3), progress=False)
    resumed = train(tiny(tmp_path / "b", algo=algo, iterations=3, resume=True), progress=False)
    assert without_wall(resumed) == without_wall(full)
    assert_events_match_metrics(tmp_path / "b" / "PlanarReach6-v1" / algo / "seed_0")


def test_one_training_process_per_run_folder(tmp_path):
    cfg = tiny(tmp_path, algo="dqn", iterations=1)
    with exclusive_lock(cfg.run_dir / "run.lock", "a test"):  # as a second process would find it
        with pytest.raises(SystemExit, match=f"another process is training {cfg.run_dir}"):
            train(cfg, progress=False)
    assert not (cfg.run_dir / "metrics.csv").exists()
    train(cfg, progress=False)  # the lock is released with its holder, and by each run that ends
    train(dataclasses.replace(cfg, resume=True), progress=False)


@pytest.mark.slow
def test_killed_mid_iteration_then_resumed_matches(tmp_path):
    """SIGKILL a real run at an arbitrary point of iteration 2, resume, compare."""
    args = ["--task", "PlanarReach6-v1", "--algo", "dqn", "--iterations", "3", "--episodes-per-iteration", "2",
            "--steps-per-episode", "10", "--dqn.learning-starts", "8", "--dqn.batch-size", "8",
            "--sim-backend", "cpu", "--device", "cpu"]
    cmd = [sys.executable, "-m", "ddpp_bench.run", *args]
    subprocess.run(cmd + ["--out-root", str(tmp_path / "a")], check=True, capture_output=True, cwd=REPO)
    proc = subprocess.Popen(cmd + ["--out-root", str(tmp_path / "b")], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = tmp_path / "b" / "PlanarReach6-v1" / "dqn" / "seed_0" / "metrics.csv"
    deadline = time.time() + 120
    while not metrics.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.05)  # inside iteration 2 (an iteration takes a few tenths of a second)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be interrupted"
    assert len(read_rows(metrics)) < 3
    subprocess.run(cmd + ["--out-root", str(tmp_path / "b"), "--resume"], check=True, capture_output=True, cwd=REPO)
    a = read_rows(tmp_path / "a" / "PlanarReach6-v1" / "dqn" / "seed_0" / "metrics.csv")
    b = read_rows(metrics)
    assert without_wall(a) == without_wall(b) and len(b) == 3
    assert_events_match_metrics(metrics.parent)  # nothing the killed run logged is duplicated


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ddpp", "dqn"])
def test_parallel_collection_keeps_the_schedule(tmp_path, algo):
    """M = 2 episodes collected by 2 CPU envs at once (one in a worker process): the same
    samples and updates per iteration as sequential collection."""
    seq = train(tiny(tmp_path / "seq", algo=algo, iterations=1), progress=False)
    par = train(tiny(tmp_path / "par", algo=algo, iterations=1, num_envs=2), progress=False)
    assert par[0]["samples"] == seq[0]["samples"] == 20
    agent_par, agent_seq = (torch.load(tmp_path / mode / "PlanarReach6-v1" / algo / "seed_0" / "checkpoint.pt",
                                       weights_only=False)["agent"] for mode in ("par", "seq"))
    assert agent_par["counters"]["env_steps"] == agent_seq["counters"]["env_steps"] == 20
    if algo == "ddpp":
        assert par[0]["gradient_steps"] >= 2 * 2  # min_steps per sub-problem, one per episode
        # N = 1 sub-problem per episode, 2 episodes, and both memories hold all 20 transitions
        assert agent_par["counters"]["subproblems"] == agent_seq["counters"]["subproblems"] == 2
    else:  # one gradient step per transition from learning_starts = 8 on
        assert par[0]["gradient_steps"] == seq[0]["gradient_steps"] == 20 - 8 + 1
        assert agent_par["counters"]["target_syncs"] == agent_seq["counters"]["target_syncs"]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ddpp", "dqn"])
def test_seeds_in_lockstep_match_seeds_trained_alone(tmp_path, algo):
    """Seeds 0 and 1 in one process (one env of 2 CPU envs, one in a worker): each run folder
    holds exactly the metrics of that seed trained alone."""
    together = train_seeds([tiny(tmp_path / "together", algo=algo, seed=s, iterations=2) for s in (0, 1)],
                           progress=False)
    for seed, rows in zip((0, 1), together):
        alone = train(tiny(tmp_path / "alone", algo=algo, seed=seed, iterations=2), progress=False)
        assert without_wall(rows) == without_wall(alone)
        saved = read_rows(tmp_path / "together" / "PlanarReach6-v1" / algo / f"seed_{seed}" / "metrics.csv")
        assert len(saved) == 2
    assert together[0] != together[1], "the two seeds trained the same run"


def test_lockstep_refuses_runs_that_differ_beyond_seed_folder_and_agent_settings(tmp_path):
    with pytest.raises(ValueError, match=r"differ only in ddpp, out_root, seed; \S+seed_1 differs in iterations"):
        train_seeds([tiny(tmp_path, seed=0, iterations=1), tiny(tmp_path, seed=1, iterations=2)])
    with pytest.raises(ValueError, match="need folders of their own"):
        train_seeds([tiny(tmp_path, seed=3), tiny(tmp_path, seed=3)])


def test_a_run_diverging_in_a_lockstep_is_named_and_the_others_keep_the_same_iteration(tmp_path, monkeypatch):
    """Every run is checked before any is saved, so the lockstep's other runs resume together."""
    from ddpp_bench.agents.base import DivergenceError
    from ddpp_bench.agents.dqn import DQNAgent
    from ddpp_bench.training import RunDiverged

    def second_diverges_in_iteration_2(agent):
        if agent.config.lr == 1e-3 and agent.env_steps > 20:  # 2 episodes x 10 steps an iteration
            raise DivergenceError("loss is nan")

    monkeypatch.setattr(DQNAgent, "check_finite", second_diverges_in_iteration_2)
    runs = [tiny(tmp_path, algo="dqn", seed=0, iterations=2),
            tiny(tmp_path, algo="dqn", seed=1, iterations=2, dqn=DQNConfig(learning_starts=8, batch_size=8, lr=1e-3))]
    with pytest.raises(RunDiverged, match="diverged in iteration 2: loss is nan") as err:
        train_seeds(runs, progress=False)
    assert err.value.run_dirs == [runs[1].run_dir]
    for run in runs:
        assert len(read_rows(run.run_dir / "metrics.csv")) == 1


def test_a_folder_holding_a_longer_run_is_refused_not_counted_as_finished(tmp_path):
    train(tiny(tmp_path, algo="dqn", iterations=2), progress=False)
    with pytest.raises(SystemExit, match="already hold 2 iterations, more than the 1 asked for"):
        train(tiny(tmp_path, algo="dqn", iterations=1, resume=True), progress=False)


def test_a_checkpoint_runs_no_code(tmp_path):
    """torch.load reads tensors and plain data only: a pickle that would run code is refused."""
    from ddpp_bench.run_folder import read_checkpoint

    class RunsCode:
        def __reduce__(self):
            return (os.mkdir, (str(tmp_path / "ran"),))

    import pickle
    (tmp_path / "checkpoint.pt").write_bytes(pickle.dumps({"format": RunsCode()}))
    with pytest.raises(SystemExit, match="is corrupt or not a ddpp-bench checkpoint"):
        read_checkpoint(tmp_path / "checkpoint.pt")
    assert not (tmp_path / "ran").exists()


def test_run_stops_survive_a_worker_process():
    """A sweep's or a study's worker re-raises them in the parent (pickled) with their runs."""
    import pickle

    from ddpp_bench.training import RunDiverged, RunInterrupted

    diverged = pickle.loads(pickle.dumps(RunDiverged("diverged in iteration 2: loss is nan", [Path("a")])))
    assert (str(diverged), diverged.run_dirs) == ("diverged in iteration 2: loss is nan", [Path("a")])
    interrupted = pickle.loads(pickle.dumps(RunInterrupted(3, [Path("a"), Path("b")])))
    assert (interrupted.done, interrupted.run_dirs, str(interrupted)) == (3, [Path("a"), Path("b")],
                                                                          str(RunInterrupted(3, [Path("a"), Path("b")])))


def test_corrupt_and_mismatched_checkpoints_get_clear_errors(tmp_path):
    train(tiny(tmp_path, algo="dqn", iterations=1), progress=False)
    with pytest.raises(SystemExit, match="other settings.*agent"):
        train(tiny(tmp_path, algo="dqn", iterations=2, resume=True,
                   dqn=DQNConfig(learning_starts=8, batch_size=16)), progress=False)
    ckpt = tmp_path / "PlanarReach6-v1" / "dqn" / "seed_0" / "checkpoint.pt"
    ckpt.write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit, match="corrupt"):
        train(tiny(tmp_path, algo="dqn", iterations=2, resume=True), progress=False)
    ckpt.unlink()
    with pytest.raises(SystemExit, match="no checkpoint"):
        train(tiny(tmp_path, algo="dqn", iterations=2, resume=True), progress=False)


def test_divergence_stops_with_message_and_keeps_last_good(tmp_path, monkeypatch):
    from ddpp_bench.agents.base import Agent, DivergenceError

    cfg = tiny(tmp_path, algo="dqn", iterations=1)
    train(cfg, progress=False)

    def diverged(self):
        raise DivergenceError("loss is nan")

    monkeypatch.setattr(Agent, "check_finite", diverged)
    with pytest.raises(SystemExit, match="diverged in iteration 2.*last good"):
        train(tiny(tmp_path, algo="dqn", iterations=2, resume=True), progress=False)
    rows = read_rows(cfg.run_dir / "metrics.csv")
    assert len(rows) == 1
    with pytest.raises(SystemExit, match="diverged in iteration 1.*No iteration finished, so .* holds no checkpoint"):
        train(tiny(tmp_path / "fresh", algo="dqn", iterations=1), progress=False)


@pytest.mark.parametrize("kw, match", [
    (dict(task="Nope-v0"), "unknown task 'Nope-v0'; valid: PlanarReach6-v1"),
    (dict(algo="ppo"), "unknown algo 'ppo'; valid: dqn, duel_dqn, ddpp, duel_ddpp, mdqn, drq, duel_ddpp_aug, bootstrapped_ddpp"),
    (dict(num_envs=2, episodes_per_iteration=5), "must divide"),
    (dict(iterations=0), "iterations must be >= 1"),
])
def test_bad_run_settings(tmp_path, kw, match):
    with pytest.raises(ValueError, match=match):
        tiny(tmp_path, **kw)


@pytest.mark.parametrize("command, args, heavy", [
    ("run", ["--help"], {"torch", "numpy", "mani_skill", "sapien", "gymnasium"}),
    ("tune", ["--help"], {"torch", "mani_skill", "sapien"}),
    ("evidence.leaderboard", ["--help"], {"torch", "mani_skill", "sapien"}),
    ("evidence.results", ["--help"], {"torch", "mani_skill", "sapien", "optuna"}),
    # the commands that make no env, at work on the committed results
    ("tune", ["--algo", "ddpp", "--protocol", "planner_demos", "--out-root", "results/tuning", "--best"],
     {"torch", "mani_skill", "sapien"}),
    ("evidence.leaderboard", ["--runs", "results/final/cloth_transfer", "--out", "{tmp}", "--no-plots", "--bootstrap-reps", "2000"],
     {"torch", "mani_skill", "sapien"}),
])
def test_commands_that_make_no_env_load_no_simulator(command, args, heavy, tmp_path):
    # python -X importtime lists every module a process imports, one per line of stderr
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", f"ddpp_bench.{command}",
                          *[a.format(tmp=tmp_path) for a in args]], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout
    imported = {line.rpartition("|")[2].strip() for line in out.stderr.splitlines()}
    assert "ddpp_bench.config" in imported and not imported & heavy


@pytest.mark.slow
def test_cli_help_documents_fields():
    out = subprocess.run([sys.executable, "-m", "ddpp_bench.run", "--help"], capture_output=True, text=True,
                         cwd=REPO, check=True).stdout
    for text in ("--task", "--algo", "--resume", "--ddpp.eta", "--dqn.epsilon-end", "--mdqn.tau", "--drq.n-step",
                 "--drq.augment-pad", "--ddpp-aug.augment-pad", "Greedy evaluation"):
        assert text in out
    bad = subprocess.run([sys.executable, "-m", "ddpp_bench.run", "--algo", "ppo"], capture_output=True, text=True, cwd=REPO)
    # tyro checks the typed choices itself, naming the valid ones.
    assert bad.returncode != 0 and "invalid choice 'ppo' for argument '--algo'" in bad.stderr and "'duel_ddpp_aug'" in bad.stderr


@pytest.mark.slow
def test_sweep_skips_finished_and_leaderboard(tmp_path):
    assert parse_seeds("0-2,7") == [0, 1, 2, 7]
    with pytest.raises(ValueError, match="bad --seeds"):
        parse_seeds("a-b")
    grid = SweepConfig(tasks=["PlanarReach6-v1"], algos=["dqn", "mdqn"], seeds="0-4", seeds_per_process=2)
    assert [[(c.algo, c.seed) for c in g] for g in grid.groups(grid.jobs())] == [
        [("dqn", 0), ("dqn", 1)], [("dqn", 2), ("dqn", 3)], [("dqn", 4)],
        [("mdqn", 0), ("mdqn", 1)], [("mdqn", 2), ("mdqn", 3)], [("mdqn", 4)]]
    # Two seeds per job in lockstep (one env of 2 CPU envs, inside a sweep worker process).
    common = dict(out_root=tmp_path, iterations=2, workers=1, dqn=TINY["dqn"])
    sweep(SweepConfig(tasks=["PlanarReach6-v1"], algos=["dqn", "duel_dqn"], seeds="0-1", seeds_per_process=2, **common))
    status = sweep(SweepConfig(tasks=["PlanarReach6-v1"], algos=["dqn", "duel_dqn"], seeds="0-1", **common))
    assert status == {}  # everything finished: nothing rerun
    # a finished run made with other settings is not this sweep's result: refused before anything trains
    before = {p: p.read_bytes() for p in tmp_path.rglob("metrics.csv")}
    other = dataclasses.replace(TINY["dqn"], lr=TINY["dqn"].lr * 2)
    with pytest.raises(SystemExit, match=r"2 run folder\(s\) hold runs made with other settings.*dqn/seed_0 \(agent\.lr\)"):
        sweep(SweepConfig(tasks=["PlanarReach6-v1"], algos=["dqn"], seeds="0-1", **common | dict(dqn=other)))
    assert {p: p.read_bytes() for p in tmp_path.rglob("metrics.csv")} == before
    ref = tmp_path / "ref.csv"
    ref.write_text("task,policy,episodes,return_mean,return_std,settings\n"
                   "PlanarReach6-v1,random,1000,-12.0,1.0,\nPlanarReach6-v1,planner,1,-6.0,0,\n")
    table = build(LeaderboardConfig(runs=tmp_path, reference=ref))
    assert {(r["task"], r["algo"]) for r in table} == {("PlanarReach6-v1", "dqn"), ("PlanarReach6-v1", "duel_dqn")}
    rows = read_rows(tmp_path / "leaderboard.csv")
    assert list(rows[0]) == LEADERBOARD_FIELDS and all(r["seeds"] == "2" for r in rows)
    # normalized score recomputed by hand from the per-seed metrics
    finals = [float(read_rows(tmp_path / "PlanarReach6-v1" / "dqn" / f"seed_{s}" / "metrics.csv")[-1]["greedy_return"])
              for s in (0, 1)]
    expected = sum((g + 12.0) / 6.0 for g in finals) / 2
    assert float(rows[0]["normalized_score_mean"]) == pytest.approx(expected, abs=1e-3)
    assert (tmp_path / "plots" / "PlanarReach6-v1.png").stat().st_size > 10_000


def test_commit_is_dirty_for_changed_code_not_for_changed_results(tmp_path):
    git = lambda *args: subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True, text=True)
    git("init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "results" / "study.db").write_text("trials: 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    head = git("rev-parse", "--short", "HEAD").stdout.strip()
    (tmp_path / "results" / "study.db").write_text("trials: 2\n")  # a tuning study moved on
    (tmp_path / "notes.txt").write_text("untracked\n")
    assert git_commit(tmp_path) == head and code_state(tmp_path) == {"commit": head, "dirty": False, "diff_sha256": ""}
    (tmp_path / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == f"{head}-dirty"
    one = code_state(tmp_path)["diff_sha256"]
    (tmp_path / "code.py").write_text("x = 3\n")
    assert len(one) == 64 and code_state(tmp_path)["diff_sha256"] not in ("", one)  # two dirty trees told apart


def test_leaderboard_bad_input(tmp_path):
    with pytest.raises(SystemExit, match="no runs folder"):
        build(LeaderboardConfig(runs=tmp_path / "missing"))
    with pytest.raises(SystemExit, match="no finished runs"):
        build(LeaderboardConfig(runs=tmp_path))
    with pytest.raises(SystemExit, match="unknown algo 'ppo'"):
        build(LeaderboardConfig(runs=tmp_path, algos=["ppo"]))


@pytest.mark.slow
def test_evaluate_cli_with_video(tmp_path):
    cfg = tiny(tmp_path, algo="dqn", iterations=1)
    train(cfg, progress=False)
    out = subprocess.run([sys.executable, "-m", "ddpp_bench.evaluate", "--run", str(cfg.run_dir), "--episodes", "1",
                          "--video", "--sim-backend", "cpu"], capture_output=True, text=True, cwd=REPO, check=True)
    assert "greedy return" in out.stdout
    assert list((cfg.run_dir / "videos").glob("*.mp4"))
    [video] = events(cfg.run_dir, size_guidance={"images": 0}).Images("greedy_video/0")
    assert video.step == 20 and video.encoded_image_string.startswith(b"GIF") and video.width <= 256
    assert len(read_rows(cfg.run_dir / "eval.csv")) == 1
    # an evaluation interrupted mid-episode leaves no partial video, and the next never replaces one
    from ddpp_bench import evaluate as evaluate_module

    def interrupted(env, agents, seeds, episodes, steps, metrics):
        env.reset(seed=seeds[0])
        env.step(torch.zeros(1, dtype=torch.long))
        raise KeyboardInterrupt

    kept = (cfg.run_dir / "videos" / "0.mp4").read_bytes()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(evaluate_module, "evaluate_greedy", interrupted)
        with pytest.raises(KeyboardInterrupt):
            evaluate_module.evaluate(evaluate_module.EvalConfig(run=cfg.run_dir, episodes=1, video=True))
    assert sorted(p.name for p in (cfg.run_dir / "videos").iterdir()) == ["0.mp4"]
    evaluate_module.evaluate(evaluate_module.EvalConfig(run=cfg.run_dir, episodes=1, video=True))
    assert sorted(p.name for p in (cfg.run_dir / "videos").iterdir()) == ["0.mp4", "1.mp4"]
    assert (cfg.run_dir / "videos" / "0.mp4").read_bytes() == kept


def test_staged_videos_move_in_only_when_the_block_ends_and_never_over_another(tmp_path):
    from ddpp_bench.evaluate import StagedVideos

    videos = tmp_path / "videos"
    with StagedVideos(None) as recording:
        assert recording is None
    (videos / ".recording-999999999-abc").mkdir(parents=True)  # a killed process's: no such pid
    (videos / ".recording-999999999-abc" / "0.mp4").write_bytes(b"half a video")
    with StagedVideos(videos) as recording:
        assert recording.name.startswith(f".recording-{os.getpid()}-")
    assert list(videos.iterdir()) == []
    with StagedVideos(videos) as recording:
        (recording / "1.mp4").write_bytes(b"first")
    assert sorted(p.name for p in videos.iterdir()) == ["0.mp4"]
    (videos / "2.mp4").write_bytes(b"a user's")
    with pytest.raises(RuntimeError), StagedVideos(videos) as recording:
        (recording / "1.mp4").write_bytes(b"partial")
        raise RuntimeError
    assert sorted(p.name for p in videos.iterdir()) == ["0.mp4", "2.mp4"]
    staged = StagedVideos(videos)
    with staged as recording:
        for name in ("1", "2"):
            (recording / f"{name}.mp4").write_bytes(name.encode())
    assert staged.published == [videos / "3.mp4", videos / "4.mp4"]
    assert {p.name: p.read_bytes() for p in videos.iterdir()} == {"0.mp4": b"first", "2.mp4": b"a user's",
                                                                   "3.mp4": b"1", "4.mp4": b"2"}


@pytest.mark.slow
def test_sweep_workers_die_with_a_killed_sweep(tmp_path):
    """kill -9 of a sweep leaves no pool worker training its queue (re-parented to PID 1)."""
    import psutil

    cmd = [sys.executable, "-m", "ddpp_bench.sweep", "--tasks", "PlanarReach6-v1", "--algos", "dqn", "--seeds", "0-3",
           "--workers", "1", "--iterations", "1000", "--episodes-per-iteration", "2", "--steps-per-episode", "10",
           "--out-root", str(tmp_path)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sweep = psutil.Process(proc.pid)
    deadline = time.time() + 120
    while not list(tmp_path.rglob("config.json")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    workers = sweep.children(recursive=True)
    assert workers and proc.poll() is None, "the sweep ended before a worker trained"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    gone, alive = psutil.wait_procs(workers, timeout=10)  # a job of 1,000 iterations would train for minutes
    for orphan in alive:
        orphan.kill()
    assert not alive, f"{[p.pid for p in alive]} outlived the sweep"


def test_progress_is_what_the_checkpoint_and_the_metrics_agree_on(tmp_path):
    from ddpp_bench.run_folder import finished_iterations

    cfg = tiny(tmp_path, iterations=2)
    train(cfg, progress=False)
    metrics = cfg.run_dir / "metrics.csv"
    assert finished_iterations(cfg.run_dir) == 2
    good = metrics.read_text()
    metrics.write_text(good + "garbage,row\n")
    with pytest.raises(SystemExit, match=r"metrics.csv: line 4 has the wrong number of columns"):
        finished_iterations(cfg.run_dir)
    iteration, samples, rest = good.splitlines()[-1].split(",", 2)
    metrics.write_text(good + f"3,{2 * int(samples)},{rest}\n")  # a third row, checkpoint at 2
    with pytest.raises(SystemExit, match=r"checkpoint.pt has done 2 iteration\(s\) and metrics.csv records 3"):
        finished_iterations(cfg.run_dir)
    metrics.write_text("\n".join(good.splitlines()[:2]) + "\n")  # killed between checkpoint and metrics
    assert finished_iterations(cfg.run_dir) == 2
    assert metrics.read_text() == good  # the cut row restored from the checkpoint: a finished run is whole
    metrics.write_text("\n".join(good.splitlines()[:2]) + "\n")
    (cfg.run_dir / "checkpoint.pt").unlink()  # a committed run: its metrics alone
    assert finished_iterations(cfg.run_dir) == 1
    for value in ("nan?", "nan", "inf"):
        metrics.write_text(good.replace(good.splitlines()[1].split(",")[2], value, 1))
        with pytest.raises(SystemExit, match=re.escape(f"line 2: train_return_mean is '{value}', not a finite number")):
            finished_iterations(cfg.run_dir)


@pytest.mark.parametrize("bad, message", [(dict(seeds="3-1"), "the range 3-1 is empty"),
                                          (dict(iterations=0), "iterations must be >= 1"),
                                          (dict(workers=0), "workers must be >= 1"),
                                          (dict(steps_per_episode=0), "steps_per_episode must be >= 1")])
def test_sweep_settings_are_checked_when_parsed(bad, message):
    with pytest.raises(ValueError, match=message):
        SweepConfig(**bad)


def test_non_finite_agent_settings_stop_the_cli_in_one_line_leaving_nothing(tmp_path):
    for value in ("inf", "nan"):
        with pytest.raises(ValueError, match=f"DDPPConfig.eta={value}: must be a finite number"):
            DDPPConfig(eta=float(value))
    done = subprocess.run([sys.executable, "-m", "ddpp_bench.run", "--algo", "duel_ddpp", "--ddpp.lr", "inf",
                           "--out-root", str(tmp_path / "runs")], capture_output=True, text=True, cwd=REPO)
    assert done.returncode != 0 and "DDPPConfig.lr=inf: must be a finite number" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "runs").exists()


def test_unwritable_paths_stop_in_one_line_naming_the_file(tmp_path):
    from ddpp_bench.io import WriteError, atomic_write_csv

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(WriteError, match=r"cannot write .*a_file/runs/PlanarReach6-v1/dqn/seed_0/run.lock: "
                                         r"Not a directory \(ENOTDIR\)"):
        train(tiny(tmp_path, algo="dqn", iterations=1, out_root=blocker / "runs"), progress=False)
    target = tmp_path / "table.csv"
    atomic_write_csv(target, [dict(a=1)], ["a"])
    assert target.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0600
    with pytest.raises(WriteError, match="cannot write .*a_file/table.csv: File exists"):
        atomic_write_csv(blocker / "table.csv", [dict(a=1)], ["a"])


@pytest.mark.parametrize("record", ["{not json", "[1, 2]", '{"task": "PlanarReach6-v1"}',
                                    '{"task": "PlanarReach6-v1", "algo": "dqn", "iterations": 1, "dqn": {"lr": -1}}'])
def test_a_malformed_run_record_stops_evaluate_in_one_line(tmp_path, record):
    from ddpp_bench.evaluate import EvalConfig, evaluate

    (tmp_path / "config.json").write_text(record)
    with pytest.raises(SystemExit, match="config.json: (not|does not hold) a run's"):
        evaluate(EvalConfig(run=tmp_path))


def test_a_run_that_never_started_leaves_nothing(tmp_path, monkeypatch):
    import ddpp_bench.training

    def no_env(*args, **kwargs):
        raise RuntimeError("failed to find a rendering device")

    monkeypatch.setattr(ddpp_bench.training, "make_env", no_env)
    out = tmp_path / "runs"
    out.mkdir()
    with pytest.raises(RuntimeError, match="rendering device"):
        train(tiny(out, algo="dqn", iterations=1), progress=False)
    assert list(out.iterdir()) == []


def test_a_full_disk_keeps_the_old_file_and_names_the_new_one(tmp_path, monkeypatch):
    import errno

    import ddpp_bench.io
    from ddpp_bench.io import WriteError, atomic_write_csv

    table = tmp_path / "metrics.csv"
    atomic_write_csv(table, [dict(a=1)], ["a"])

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ddpp_bench.io.os, "fsync", full)
    with pytest.raises(WriteError, match=r"cannot write .*metrics.csv: No space left on device \(ENOSPC\)"):
        atomic_write_csv(table, [dict(a=2)], ["a"])
    assert table.read_text() == "a\n1\n" and [p.name for p in tmp_path.iterdir()] == ["metrics.csv"]


def test_threads_follow_the_machine_and_a_resumed_run_keeps_its_count(tmp_path, monkeypatch):
    import ddpp_bench.run_record as run_record
    monkeypatch.setattr(run_record, "available_cores", lambda: 4)
    cfg = tiny(tmp_path, algo="dqn", iterations=1)
    assert cfg.torch_threads is None and run_record.with_threads(cfg).torch_threads == 4  # a lone run: every core
    jobs = SweepConfig(tasks=["PlanarReach6-v1"], algos=["dqn"], seeds="0-1", workers=2, out_root=tmp_path).jobs()
    assert [j.torch_threads for j in jobs] == [2, 2]  # a sweep shares them out
    train(dataclasses.replace(cfg, torch_threads=1), progress=False)
    record = json.loads((cfg.run_dir / "config.json").read_text())
    assert record["torch_threads"] == 1 and record["starts"][0]["torch_threads"] == 1
    # resumed without a count: the recorded one, whatever the machine now has
    assert run_record.with_threads(cfg).torch_threads == 1
    assert SweepConfig(tasks=["PlanarReach6-v1"], algos=["dqn"], seeds="0", workers=2,
                       out_root=tmp_path).jobs()[0].torch_threads == 1
    train(dataclasses.replace(cfg, iterations=2, resume=True), progress=False)
    assert json.loads((cfg.run_dir / "config.json").read_text())["starts"][1]["torch_threads"] == 1


def test_a_checkpoint_from_before_newer_settings_resumes(tmp_path):
    """A checkpoint written before a setting existed (the evaluation count in the identity, the
    agent's RND fields) resumes into the settings it was made with, and refuses others."""
    cfg = tiny(tmp_path, algo="dqn", iterations=2)
    train(dataclasses.replace(cfg, iterations=1), progress=False)
    checkpoint = cfg.run_dir / "checkpoint.pt"
    state = torch.load(checkpoint, weights_only=False)
    del state["identity"]["eval_episodes"]
    for group in (state["identity"]["agent"], state["agent"]["config"]):
        del group["rnd_weight"], group["rnd_lr"]
    torch.save(state, checkpoint)
    rows = train(dataclasses.replace(cfg, resume=True), progress=False)
    assert len(rows) == 2
    with pytest.raises(SystemExit, match="eval_episodes differ"):
        train(dataclasses.replace(cfg, iterations=3, resume=True, eval_episodes=4), progress=False)


def test_evaluate_plays_the_seeds_of_an_in_training_evaluation(tmp_path, monkeypatch):
    import ddpp_bench.evaluate
    import ddpp_bench.training
    from ddpp_bench.evaluate import EvalConfig, evaluate
    from ddpp_bench.rollout import evaluate_greedy

    def recording(calls):
        def record(env, agents, base_seeds, episodes, *args):
            calls.append((list(base_seeds), episodes))
            return evaluate_greedy(env, agents, base_seeds, episodes, *args)
        return record

    trained, played = [], []
    monkeypatch.setattr(ddpp_bench.training, "evaluate_greedy", recording(trained))
    monkeypatch.setattr(ddpp_bench.evaluate, "evaluate_greedy", recording(played))
    cfg = tiny(tmp_path, algo="dqn", seed=3, iterations=2, eval_episodes=2)
    rows = train(cfg, progress=False)
    returns = evaluate(EvalConfig(run=cfg.run_dir, episodes=2, seeds_of=(2, 2)))
    assert played == [trained[-1]] and len({seeds[0] for seeds, _ in trained}) == 2
    assert statistics.mean(returns) == pytest.approx(rows[-1]["greedy_return"], abs=1e-5)
    evaluate(EvalConfig(run=cfg.run_dir, episodes=3, seeds_of=(2, 3)))  # a 3-episode run's placements
    assert played[-1] == ([trained[0][0][0] + 3], 3)
    evaluate(EvalConfig(run=cfg.run_dir, episodes=1))
    assert played[-1][0] not in [seeds for seeds, _ in trained]
    with pytest.raises(SystemExit, match="--seeds-of takes an iteration and an episode count, both >= 1"):
        evaluate(EvalConfig(run=cfg.run_dir, seeds_of=(0, 2)))


def _interrupt_once_trained(cmd: list[str], metrics_glob: str, root: Path) -> tuple[subprocess.CompletedProcess, list]:
    """Start ``cmd``, press Ctrl-C (SIGINT to its process group, as a terminal does) once a run
    has finished an iteration; return how it ended and the processes it had started."""
    import psutil

    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.time() + 180
    while not list(root.glob(metrics_glob)) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, "the command ended before Ctrl-C"
    children = psutil.Process(proc.pid).children(recursive=True)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err), children


@pytest.mark.slow
def test_ctrl_c_stops_a_run_in_one_line_that_says_how_to_resume_it(tmp_path):
    args = ["--task", "PlanarReach6-v1", "--algo", "dqn", "--iterations", "1000", "--episodes-per-iteration", "2",
            "--steps-per-episode", "10", "--sim-backend", "cpu", "--device", "cpu", "--out-root", str(tmp_path)]
    done, _ = _interrupt_once_trained([sys.executable, "-m", "ddpp_bench.run", *args], "*/*/seed_0/metrics.csv",
                                      tmp_path)
    lines = [line for line in done.stderr.splitlines() if line.strip() and "it/s]" not in line and "%|" not in line]
    assert done.returncode == 130 and "Traceback" not in done.stderr
    assert len(lines) == 1 and "interrupted at iteration" in lines[0], done.stderr
    resume = shlex.split(lines[0].split("resume with: ")[1])
    assert resume[:2] == ["ddpp-bench", "run"] and resume[-1] == "--resume"
    run_dir = tmp_path / "PlanarReach6-v1" / "dqn" / "seed_0"
    kept = len(read_rows(run_dir / "metrics.csv"))
    again = [a if a != "1000" else str(kept + 1) for a in resume[2:]]  # the same run, one iteration further
    subprocess.run([sys.executable, "-m", "ddpp_bench.run", *again], cwd=REPO, check=True, capture_output=True)
    assert len(read_rows(run_dir / "metrics.csv")) == kept + 1


@pytest.mark.slow
def test_ctrl_c_stops_a_sweep_and_its_workers_in_one_line(tmp_path):
    import psutil

    cmd = [sys.executable, "-m", "ddpp_bench.sweep", "--tasks", "PlanarReach6-v1", "--algos", "dqn", "--seeds", "0-1",
           "--workers", "2", "--iterations", "1000", "--episodes-per-iteration", "2", "--steps-per-episode", "10",
           "--out-root", str(tmp_path)]
    done, workers = _interrupt_once_trained(cmd, "*/*/seed_*/metrics.csv", tmp_path)
    assert done.returncode == 130 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith("sweep interrupted")
    assert workers and not psutil.wait_procs(workers, timeout=10)[1], "a worker outlived the interrupted sweep"


@pytest.mark.parametrize("fault", [KeyboardInterrupt, RuntimeError])
def test_a_run_stopped_before_its_first_iteration_ends_leaves_nothing(tmp_path, monkeypatch, fault):
    from ddpp_bench import training

    def stopped(*args):
        raise fault("stopped")

    cfg = tiny(tmp_path / "runs", algo="dqn", iterations=2)
    (tmp_path / "runs").mkdir()
    monkeypatch.setattr(training, "_train_iteration", stopped)
    with pytest.raises(fault) as stop:
        train(cfg, progress=False)
    if fault is KeyboardInterrupt:
        assert isinstance(stop.value, training.RunInterrupted) and stop.value.done == 0
        assert "had no finished iteration to keep, and nothing of it was left" in str(stop.value)
    assert list((tmp_path / "runs").iterdir()) == []  # no config.json, lock or folder to trip over
    # a file of the user's keeps the folder, and the run's own files still go
    (cfg.run_dir).mkdir(parents=True)
    (cfg.run_dir / "notes.txt").write_text("mine")
    with pytest.raises(fault):
        train(cfg, progress=False)
    assert [p.name for p in cfg.run_dir.iterdir()] == ["notes.txt"]
    monkeypatch.undo()
    train(cfg, progress=False)  # and the same command starts it again
    assert len(read_rows(cfg.run_dir / "metrics.csv")) == 2


def test_ctrl_c_while_the_first_checkpoint_is_written_says_nothing_was_kept(tmp_path, monkeypatch):
    """The trial's race: Ctrl-C inside RunFolder.save, after the iteration's row was made but before
    its checkpoint was on disk. The message counts what the checkpoint keeps (none), as the folder,
    removed, says."""
    from ddpp_bench import run_folder, training

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    cfg = tiny(tmp_path / "runs", algo="dqn", iterations=2)
    monkeypatch.setattr(run_folder, "atomic_torch_save", interrupted)
    with pytest.raises(training.RunInterrupted) as stop:
        train(cfg, progress=False)
    assert stop.value.done == 0 and "had no finished iteration to keep" in str(stop.value)
    assert not cfg.run_dir.exists()


def test_a_finished_run_resumed_keeps_its_record_whole_or_refuses_another_runs(tmp_path, capsys):
    cfg = dataclasses.replace(tiny(tmp_path, algo="dqn", iterations=1), resume=True)
    train(cfg, progress=False)
    config = cfg.run_dir / "config.json"
    record = config.read_text()
    config.unlink()
    train(cfg, progress=False)  # already finished: its lost record comes back from the checkpoint
    assert "already finished" in capsys.readouterr().out and json.loads(config.read_text()) == json.loads(record)
    config.write_text(json.dumps(json.loads(record) | {"seed": 4}))
    with pytest.raises(SystemExit, match=r"config.json records seed 4, but the run in this folder \(its checkpoint\) "
                                         r"is PlanarReach6-v1 dqn seed 0"):
        train(cfg, progress=False)


def test_a_lost_config_json_is_restored_from_the_checkpoint_with_every_start(tmp_path):
    cfg = tiny(tmp_path, algo="dqn", iterations=1)
    train(cfg, progress=False)
    config = cfg.run_dir / "config.json"
    first = json.loads(config.read_text())
    config.unlink()
    train(dataclasses.replace(cfg, iterations=2, resume=True), progress=False)
    restored = json.loads(config.read_text())
    assert [s["iteration"] for s in restored["starts"]] == [0, 1]
    assert restored["starts"][0] == first["starts"][0] and restored["commit"] == first["commit"]
    # a checkpoint from before it kept the record cannot restore it: the resume is refused
    state = torch.load(cfg.run_dir / "checkpoint.pt", weights_only=False)
    state.pop("record")
    torch.save(state, cfg.run_dir / "checkpoint.pt")
    config.unlink()
    with pytest.raises(SystemExit, match="lost its config.json and its checkpoint holds no copy"):
        train(dataclasses.replace(cfg, iterations=3, resume=True), progress=False)
