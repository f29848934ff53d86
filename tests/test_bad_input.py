"""Bad input, one case per line, through ``ddpp-bench <command>`` as a user types it: every case
ends with its exit status and a message that names the problem (one line, where the project
writes it; tyro's usage box names the flag), never a traceback, and changes no file outside the
folder that the command was told to write. The corrupted run folders are read by the
leaderboard and the diagnosis (the run is listed as skipped, never averaged) and resumed by a
run (the checkpoint repairs metrics.csv, or the resume is refused, saying which)."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from ddpp_bench.__main__ import main as ddpp_bench
from ddpp_bench.agents import DQNConfig
from ddpp_bench.config import MAX_SEED, RunConfig
from ddpp_bench.io import atomic_write_csv, read_csv
from ddpp_bench.run_folder import metric_fields

REACH = "PlanarReach6-v1"
TYRO = 2  # tyro's exit status for a flag it refuses
OURS = 1  # a command's one-line refusal (SystemExit with a message)
SKIPS = 0  # a reader that lists a corrupted run as skipped and reads the others


@dataclass
class Outcome:
    code: int
    message: str  # the one-line refusal, or everything printed


def invoke(argv: list[str], capsys, monkeypatch) -> Outcome:
    monkeypatch.setattr(sys, "argv", ["ddpp-bench", *argv])
    try:
        ddpp_bench(argv)
        code, message = 0, ""
    except SystemExit as stop:  # any other exception fails the case with its traceback
        code, message = (OURS, stop.code) if isinstance(stop.code, str) else (stop.code or 0, "")
    out = capsys.readouterr()
    return Outcome(code, message or out.err + out.out)


def flat(text: str) -> str:
    """Text with tyro's box drawing and line wrapping taken out."""
    return " ".join(re.sub(r"[│─╭╮╰╯]", " ", text).split())


def snapshot(root: Path, outside: Path | None = None) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*")
            if p.is_file() and not (outside and (p == outside or outside in p.parents))}


def write_run(runs: Path, seed: int, greedy: list[float], task: str = REACH, algo: str = "dqn") -> Path:
    rows = [dict.fromkeys(metric_fields(task), "") | dict(
        iteration=i + 1, samples=150 * (i + 1), train_return_mean=g, train_return_std=0.0, greedy_return=g,
        start_value=-3.0, start_policy_entropy=0.5, train_min_l1_dist=0.3, gradient_steps=10 * (i + 1),
        wall_seconds=1.0) for i, g in enumerate(greedy)]
    folder = runs / task / algo / f"seed_{seed}"
    atomic_write_csv(folder / "metrics.csv", rows, metric_fields(task))
    (folder / "config.json").write_text(json.dumps(dict(task=task, algo=algo, seed=seed, iterations=len(greedy),
                                                        eval_episodes=1, episodes_per_iteration=5,
                                                        steps_per_episode=30, commit="abc1234")))
    return folder


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A user's folder: runs to read, a trained run to resume and evaluate, files of other kinds."""
    from ddpp_bench.training import train

    ws = tmp_path_factory.mktemp("ws")
    for seed in range(3):
        write_run(ws / "runs", seed, [-10.0, -9.0 + seed / 10])
    for seed in range(3):
        write_run(ws / "diag" / "expt", seed, [-10.0, -9.0 + seed / 10])
    for seed in range(3):  # a folder whose third seed was trained with another learning rate
        mixed = write_run(ws / "mixed", seed, [-10.0, -9.0 + seed / 10])
    record = json.loads((mixed / "config.json").read_text())
    (mixed / "config.json").write_text(json.dumps(record | {"dqn": {"lr": 0.01}}))
    train(RunConfig(task=REACH, algo="dqn", iterations=1, episodes_per_iteration=2, steps_per_episode=10,
                    out_root=ws / "trained", sim_backend="cpu", device="cpu",
                    dqn=DQNConfig(learning_starts=8, batch_size=8)), progress=False)
    shutil.copytree(ws / "trained" / REACH / "dqn" / "seed_0", ws / "evaluated")
    shutil.copytree(ws / "trained" / REACH / "dqn" / "seed_0", ws / "moved" / REACH / "dqn" / "seed_5")
    (ws / "evaluated" / "eval.csv").write_text("my,notes\nimportant,data\n")
    (ws / "notes.txt").write_text("my notes, not a table\n")
    (ws / "leaderboard.md").write_text("# my leaderboard notes\n")
    (ws / "figures" / "plots").mkdir(parents=True)
    (ws / "figures" / "plots" / "PlanarReach6-v1.png").write_bytes(b"\x89PNG my own picture")
    (ws / "table.csv").write_text("a,b\n1,2\n")
    (ws / "binary.bin").write_bytes(bytes(range(256)) * 4)
    (ws / "notadb").mkdir()
    (ws / "notadb" / "binary.bin.db").write_bytes(bytes(range(256)) * 4)  # a study file that is no database
    (ws / "reference_no_columns.csv").write_text("task,policy\nPlanarReach6-v1,random\n")
    (ws / "reference_bad_policy.csv").write_text("task,policy,episodes,return_mean,return_std,settings,plan\n"
                                                 "PlanarReach6-v1,lucky,1,0.0,0.0,,\n")
    (ws / "reference_text_return.csv").write_text("task,policy,episodes,return_mean,return_std,settings,plan\n"
                                                  "PlanarReach6-v1,random,1,lots,0.0,,\n")
    (ws / "reference_nan_return.csv").write_text("task,policy,episodes,return_mean,return_std,settings,plan\n"
                                                 "PlanarReach6-v1,random,1,nan,0.0,,\n")
    (ws / "reference_bad_plan.csv").write_text("task,policy,episodes,return_mean,return_std,settings,plan\n"
                                               "PlanarReach6-v1,planner,1,1.0,0.0,,up up\n")
    (ws / "empty.csv").write_text("")
    (ws / "reference_twice.csv").write_text("task,policy,episodes,return_mean,return_std,settings,plan\n"
                                            "PlanarReach6-v1,random,1,-12.2,0.0,,\nPlanarReach6-v1,random,1,-1.0,0.0,,\n")
    (ws / "a_folder.csv").mkdir()
    return ws


TRAIN = ["--task", REACH, "--algo", "dqn", "--iterations", "1", "--episodes-per-iteration", "2",
         "--steps-per-episode", "10", "--sim-backend", "cpu", "--device", "cpu", "--out-root", "out"]

# (command line, exit status, what the message names). "out" is where a case may write.
FLAG_CASES = [
    # run: the run's own settings
    *[(["run", *TRAIN, "--seed", seed], TYRO, fragment) for seed, fragment in [
        ("-1", f"seed must be in [0, {MAX_SEED}]"), (str(MAX_SEED + 1), f"seed must be in [0, {MAX_SEED}]"),
        (str(2**63), f"seed must be in [0, {MAX_SEED}]"), ("abc", "--seed"), ("1.5", "--seed"), ("", "--seed")]],
    *[(["run", *TRAIN, flag, value], TYRO, fragment) for flag, value, fragment in [
        ("--num-envs", "0", "num_envs must be >= 1"), ("--num-envs", "-3", "num_envs must be >= 1"),
        ("--num-envs", "3", "num_envs=3 must divide episodes_per_iteration=2"),
        ("--num-envs", "1000000", "num_envs=1000000 must divide"),
        ("--iterations", "0", "iterations"), ("--iterations", "-5", "iterations"),
        ("--episodes-per-iteration", "0", "episodes_per_iteration"), ("--steps-per-episode", "0", "steps_per_episode"),
        ("--eval-episodes", "-1", "eval_episodes must be >= 0"), ("--torch-threads", "0", "torch_threads must be >= 1"),
        ("--torch-threads", "10000", "torch_threads must be at most 1024, got 10000"),
        ("--iterations", "99999999999999999999", "iterations x episodes_per_iteration = 99999999999999999999 x 2 is "
                                                 "above 100003"),
        ("--eval-episodes", "200000", "iterations x eval_episodes = 1 x 200000 is above 100003"),
        ("--task", "PlanarReach7-v1", "--task"), ("--algo", "ppo", "--algo"), ("--protocol", "mine", "--protocol"),
        ("--device", "tpu", "--device"), ("--sim-backend", "physx", "--sim-backend"),
        ("--agent-obs", "depth", "--agent-obs")]],
    *[(["run", *TRAIN[:3], "ddpp", *TRAIN[4:], flag, value], TYRO, fragment) for flag, value, fragment in [
        ("--ddpp.eta", "1e300", "DDPPConfig.eta=1e+300: must be in [0.001, 1000]"),
        ("--ddpp.eta", "1e-300", "DDPPConfig.eta=1e-300: must be in [0.001, 1000]"),
        ("--ddpp.eta", "0", "DDPPConfig.eta=0.0"), ("--ddpp.eta", "-1", "DDPPConfig.eta=-1.0"),
        ("--ddpp.eta", "nan", "DDPPConfig.eta=nan: must be a finite number"),
        ("--ddpp.eta", "inf", "DDPPConfig.eta=inf: must be a finite number"),
        ("--ddpp.gamma", "1", "DDPPConfig.gamma=1.0: must be in [0, 1)"),
        ("--ddpp.gamma", "-0.1", "DDPPConfig.gamma=-0.1"), ("--ddpp.lr", "0", "DDPPConfig.lr=0.0: must be > 0"),
        ("--ddpp.lr", "-inf", "DDPPConfig.lr=-inf"), ("--ddpp.threshold", "0", "DDPPConfig.threshold=0.0"),
        ("--ddpp.ratio", "1", "DDPPConfig.ratio=1.0"), ("--ddpp.min-steps", "0", "DDPPConfig.min_steps=0"),
        ("--ddpp.max-steps", "1", "DDPPConfig.max_steps=1: must be >= min_steps (10)"),
        ("--ddpp.memory-iterations", "0", "DDPPConfig.memory_iterations=0"),
        ("--ddpp.num-subproblems", "0", "DDPPConfig.num_subproblems=0"),
        ("--ddpp.batch-size", "0", "DDPPConfig.batch_size=0"), ("--ddpp.operator", "max", "--ddpp.operator"),
        ("--ddpp.memory-capacity", "0", "DDPPConfig.memory_capacity=0"),
        ("--ddpp.augment-intensity", "0.5", "DDPPConfig.augment_intensity=0.5"),
        ("--ddpp.hold-mu", "1", "DDPPConfig.hold_mu=1.0"), ("--ddpp.rnd-weight", "-1", "DDPPConfig.rnd_weight=-1.0")]],
    *[(["run", *TRAIN, flag, value], TYRO, fragment) for flag, value, fragment in [
        ("--dqn.epsilon-start", "2", "DQNConfig.epsilon_start=2.0"), ("--dqn.n-step", "0", "DQNConfig.n_step=0"),
        ("--dqn.replay-ratio", "0", "DQNConfig.replay_ratio=0.0"),
        ("--dqn.target-update-interval", "0", "DQNConfig.target_update_interval=0"),
        ("--dqn.learning-starts", "0", "DQNConfig.learning_starts=0"), ("--dqn.loss", "l1", "--dqn.loss"),
        ("--dqn.optimizer", "sgd", "--dqn.optimizer"), ("--dqn.rms-eps", "0", "DQNConfig.rms_eps=0.0"),
        ("--dqn.exploration-steps", "0", "DQNConfig.exploration_steps=0")]],
    # run: sizes, checked before anything is allocated or written
    (["run", *TRAIN, "--dqn.memory-capacity", str(10**12)], OURS, "lower --dqn.memory-capacity"),
    (["run", *TRAIN, "--dqn.memory-capacity", str(10**9)], OURS, "more than this machine's memory and swap"),
    (["run", *TRAIN[:6], "--episodes-per-iteration", "1000", *TRAIN[8:], "--num-envs", "1000"], OURS,
     "and their 1000 CPU envs 250 GiB"),
    # run: named inputs
    (["run", *TRAIN, "--reference", "missing.csv"], OURS, "reference table missing.csv does not exist"),
    (["run", *TRAIN, "--reference", "notes.txt"], OURS, "notes.txt is not a reference table"),
    (["run", *TRAIN, "--reference", "binary.bin"], OURS, "binary.bin is unreadable"),
    (["run", *TRAIN, "--reference", "empty.csv"], OURS, "empty.csv is not a reference table"),
    (["run", *TRAIN, "--reference", "a_folder.csv"], OURS, "a_folder.csv is unreadable"),
    (["run", *TRAIN, "--reference", "reference_no_columns.csv"], OURS, "no return_mean column"),
    (["run", *TRAIN, "--reference", "reference_bad_policy.csv"], OURS, "policy 'lucky' is none of"),
    (["run", *TRAIN, "--reference", "reference_text_return.csv"], OURS, "return_mean 'lots' is not a finite number"),
    (["run", *TRAIN, "--reference", "reference_nan_return.csv"], OURS, "return_mean 'nan' is not a finite number"),
    (["run", *TRAIN, "--reference", "reference_bad_plan.csv"], OURS, "is not space-separated action indices"),
    # sweep: seed lists and sizes
    *[(["sweep", "--tasks", REACH, "--algos", "dqn", "--seeds", seeds, "--out-root", "out"], TYRO, fragment)
      for seeds, fragment in [
          ("0-", "bad --seeds '0-': '0-' is not a seed"), ("-3", "bad --seeds '-3'"), ("1,,2", "an empty part"),
          ("", "an empty part"), ("3,3", "seed(s) 3 given twice"), ("0-2,1", "seed(s) 1 given twice"),
          ("5-2", "the range 5-2 is empty"), ("a", "'a' is not a seed"), ("0-1000000000", "seed 1000000000 is above"),
          (f"0-{10**30}", "is above 42937"), ("0 - 3", "'0 - 3' is not a seed"), ("0x10", "'0x10' is not a seed"),
          ("1e3", "'1e3' is not a seed"), ("0-4-8", "'0-4-8' is not a seed"), (",", "an empty part")]],
    *[(["sweep", "--tasks", REACH, "--algos", "dqn", "--seeds", "0", flag, value, "--out-root", "out"], TYRO, fragment)
      for flag, value, fragment in [
          ("--workers", "0", "workers must be >= 1"), ("--seeds-per-process", "0", "seeds_per_process must be >= 1"),
          ("--num-envs", "0", "num_envs must be >= 1"), ("--num-envs", "4", "num_envs=4 must divide"),
          ("--iterations", "0", "iterations"), ("--dqn.gamma", "2", "DQNConfig.gamma=2.0")]],
    (["sweep", "--tasks", "Nope-v0", "--seeds", "0"], TYRO, "--tasks"),
    (["sweep", "--algos", "ppo", "--seeds", "0"], TYRO, "--algos"),
    # tune
    *[(["tune", "--algo", "dqn", "--seeds", seeds, "--out-root", "out"], TYRO, fragment) for seeds, fragment in [
        ("100-", "'100-' is not a seed"), ("100,100", "seed(s) 100 given twice"), ("5", "tuning seeds must be >= 100"),
        ("100-1000000", "is above 42937"), ("", "an empty part")]],
    (["tune", "--algo", "dqn", "--trials", "0", "--out-root", "out"], TYRO, "trials must be >= 1"),
    (["tune", "--algo", "dqn", "--workers", "0", "--out-root", "out"], TYRO, "workers must be >= 1"),
    (["tune", "--algo", "dqn", "--trials-per-process", "0", "--out-root", "out"], TYRO, "trials_per_process must be >= 1"),
    (["tune", "--algo", "dqn", "--trials-per-process", "2", "--workers", "2", "--out-root", "out"], TYRO,
     "give it with workers=1, not 2"),
    (["tune", "--algo", "duel_ddpp", "--trials-per-process", "2", "--population", "--out-root", "out"], TYRO,
     "population members of duel_ddpp must agree in eta, which is tuned"),
    (["tune", "--algo", "dqn", "--study", "", "--out-root", "out"], TYRO, "study name '' must be a plain file name"),
    (["tune", "--algo", "dqn", "--sampler-seed", "-1", "--out-root", "out"], TYRO, "sampler_seed must be in [0, 2**32 - 1e6)"),
    (["tune", "--algo", "dqn", "--study", "binary.bin", "--out-root", "notadb", "--trials", "1", "--iterations", "1",
      "--objective-iterations", "1"], OURS, "notadb/binary.bin.db is not an Optuna study database"),
    (["tune", "--algo", "dqn", "--study", "binary.bin", "--out-root", "notadb", "--best"], OURS,
     "notadb/binary.bin.db is not an Optuna study database"),
    (["tune", "--algo", "dqn", "--study", "../escape", "--out-root", "out"], TYRO, "must be a plain file name"),
    # experiments
    (["experiments", "--stages", "nope"], TYRO, "--stages"),
    (["experiments", "--algos", "ppo"], TYRO, "--algos"),
    # evaluate
    (["evaluate", "--run", "missing"], OURS, "missing/config.json: no such file"),
    (["evaluate", "--run", "notes.txt"], OURS, "notes.txt/config.json"),
    (["evaluate", "--run", "runs/PlanarReach6-v1/dqn/seed_0"], OURS, "config.json: does not hold a run's settings"),
    (["evaluate", "--run", "trained/PlanarReach6-v1/dqn/seed_0", "--episodes", "0"], OURS, "--episodes must be >= 1"),
    (["evaluate", "--run", "trained/PlanarReach6-v1/dqn/seed_0", "--seeds-of", "0", "1"], OURS, "--seeds-of takes"),
    (["evaluate", "--run", "trained/PlanarReach6-v1/dqn/seed_0", "--seeds-of", "9", "1"], OURS,
     "--seeds-of: iteration 9 is past the run's last, 1"),
    (["evaluate", "--run", "trained/PlanarReach6-v1/dqn/seed_0", "--episodes", "x"], TYRO, "--episodes"),
    # leaderboard
    (["leaderboard", "--runs", "missing"], OURS, "no runs folder missing"),
    (["leaderboard", "--runs", "notes.txt"], OURS, "no runs folder notes.txt"),
    (["leaderboard", "--runs", "trained", "--tasks", "FlipCloth-v0"], OURS, "no finished runs under trained"),
    (["leaderboard", "--runs", "runs", "--reference", "missing.csv", "--out", "out"], OURS, "missing.csv does not exist"),
    (["leaderboard", "--runs", "runs", "--reference", "notes.txt", "--out", "out"], OURS, "not a reference table"),
    (["leaderboard", "--runs", "runs", "--reference", "reference_text_return.csv", "--out", "out"], OURS,
     "return_mean 'lots'"),
    (["leaderboard", "--runs", "runs", "--out", ".", "--no-plots", "--bootstrap-reps", "100"], OURS,
     "leaderboard.md exists and is not a leaderboard's tables"),
    (["leaderboard", "--runs", "runs", "--out", "figures", "--bootstrap-reps", "100"], OURS,
     "figures/plots/PlanarReach6-v1.png exists and is not a figure this project drew"),
    (["leaderboard", "--runs", "mixed", "--out", "out", "--no-plots", "--bootstrap-reps", "100"], OURS,
     "mixed/PlanarReach6-v1/dqn mixes runs of other settings (agent.lr differ between seed_0 and seed_2)"),
    (["leaderboard", "--runs", "runs", "--bootstrap-reps", "0"], TYRO, "bootstrap_reps must be in [100, 1000000]"),
    (["leaderboard", "--runs", "runs", "--bootstrap-reps", "2"], TYRO, "bootstrap_reps must be in [100, 1000000]"),
    (["leaderboard", "--runs", "runs", "--bootstrap-reps", str(10**11)], TYRO, "bootstrap_reps must be in"),
    (["leaderboard", "--runs", "runs", "--bootstrap-seed", "-1"], TYRO, "bootstrap_seed must be in [0, 2**32)"),
    (["leaderboard", "--runs", "runs", "--profile-reps", "-1"], TYRO, "profile_reps must be in [100, 1000000]"),
    (["leaderboard", "--runs", "runs", "--tasks", "Nope"], TYRO, "--tasks"),
    (["leaderboard", "--runs", "runs", "--algos", "ppo"], TYRO, "--algos"),
    (["leaderboard", "--runs", "runs", "--tasks"], TYRO, "--tasks is given no values"),
    (["leaderboard", "--runs", "runs", "--out", "notes.txt"], TYRO, "--out notes.txt is a file, not a folder"),
    (["sweep", "--seeds", "\u0663", "--out-root", "out"], OURS, "is written with digits other than 0-9"),
    (["reference", "--stop-weights", "nan", "--out", "out/ref.csv"], OURS, "--stop-weights must be finite and >= 0"),
    # rerun: every original checked before anything trains
    (["rerun", "missing", "--out-root", "out"], OURS, "missing/config.json: no such file"),
    (["rerun", "notes.txt", "--out-root", "out"], OURS, "notes.txt/config.json"),
    (["rerun", "runs/PlanarReach6-v1/dqn/seed_0", "--out-root", "out"], OURS,
     "config.json: does not hold a run's settings"),
    (["rerun", "moved/PlanarReach6-v1/dqn/seed_5", "--out-root", "out"], OURS,
     "records seed 0 of PlanarReach6-v1 dqn, but the folder lies at PlanarReach6-v1/dqn/seed_5"),
    # diagnosis and results
    (["diagnosis", "--runs", "missing"], OURS, "no diagnosis folder missing"),
    (["diagnosis", "--runs", "diag", "--reference", "missing.csv", "--out", "out/summary.csv"], OURS,
     "missing.csv does not exist"),
    (["diagnosis", "--runs", "diag", "--out", "notes.txt"], OURS, "notes.txt exists and is not a readable table"),
    (["results", "--bootstrap-reps", "0"], TYRO, "bootstrap_reps must be in [100, 1000000]"),
    (["results", "--root", "missing", "--docs-root", "None"], OURS, "no results folder missing"),
    (["results", "--root", "missing", "--docs-root", "out"], TYRO, "--docs-root out holds none of README.md"),
    # reference: refused before anything is computed, nothing replaced
    (["reference", "--tasks", REACH, "--out", "notes.txt"], OURS, "notes.txt exists and is not this command's table"),
    (["reference", "--tasks", REACH, "--out", "table.csv"], OURS, "table.csv exists and is not this command's table"),
    (["reference", "--tasks", REACH, "--out", "a_folder.csv"], OURS, "a_folder.csv is a folder; name a file to write"),
    (["reference", "--tasks", REACH, "--out", "out/r.csv", "--random-episodes", "0"], OURS, "random_episodes"),
    (["reference", "--tasks", REACH, "--out", "out/r.csv", "--beam-width", "0"], OURS, "beam_width"),
    (["reference", "--tasks", "Nope", "--out", "out/r.csv"], TYRO, "--tasks"),
    # verdict-check
    (["verdict-check", "--runs", "runs", "--task", REACH, "--better", "dqn", "--worse", "ddpp", "--seeds", "0-"], TYRO,
     "'0-' is not a seed"),
    (["verdict-check", "--runs", "runs", "--task", REACH, "--better", "dqn"], OURS, "--worse, --seeds missing"),
    (["verdict-check", "--runs", "runs", "--task", REACH, "--better", "dqn", "--worse", "ddpp", "--seeds", "0-1",
      "--out-root", "out"], OURS, "the check needs every run of the claim finished and intact"),
    # found by an independent trial of 358 cases
    (["run", *TRAIN[:3], "ddpp", *TRAIN[4:], "--ddpp.memory-capacity", "5"], OURS,
     "below the 60 slots DDPP's local memory holds"),
    (["run", *TRAIN[:-2], "--device", "cuda", "--out-root", "out"] if not __import__("torch").cuda.is_available()
     else ["run", *TRAIN, "--device", "tpu"], OURS if not __import__("torch").cuda.is_available() else TYRO, "--device"),
    (["run", "--task", "FlipCloth-v0", "--algo", "dqn", "--protocol", "custom", "--agent-obs", "joint_angles",
      *TRAIN[4:]], OURS, "needs a task whose joint angles are its whole state"),
    (["run", "--task", "FlipCloth-v0", "--algo", "dqn", "--protocol", "planner_demos", *TRAIN[4:]], OURS,
     "--demos needs a planner plan for FlipCloth-v0"),
    (["run", *TRAIN[:-1], "out/" + "a" * 300], OURS, "File name too long"),
    (["leaderboard", "--runs", "runs", "--out", "out/" + "a" * 300, "--no-plots", "--bootstrap-reps", "100"], OURS,
     "File name too long"),
    (["sweep", "--tasks", "--algos", "dqn", "--seeds", "0", "--out-root", "out"], TYRO, "--tasks is given no values"),
    (["sweep", "--algos", "--seeds", "0", "--out-root", "out"], TYRO, "--algos is given no values"),
    (["experiments", "--stages"], TYRO, "--stages is given no values"),
    (["experiments", "--stages", "cloth", "--algos"], TYRO, "--algos is given no values"),
    (["experiments", "--stages", "cloth", "--workers", "0"], TYRO, "ExperimentsConfig.workers=0"),
    (["rerun", "--out-root", "out"], TYRO, "name at least one run folder"),
    (["rerun", "trained/PlanarReach6-v1/dqn/seed_0", "--eval-episodes", "-1", "--out-root", "out"], TYRO,
     "eval_episodes must be >= 0"),
    (["verdict-check", "--runs", "runs", "--task", REACH, "--better", "dqn", "--worse", "dqn", "--seeds", "0"], TYRO,
     "--better and --worse are both dqn"),
    (["verdict-check", "--runs", "runs", "--bootstrap-seed", "-1"], TYRO, "bootstrap_seed must be in [0, 2**32)"),
    (["tune", "--algo", "dqn", "--objective-iterations", "0", "--out-root", "out"], TYRO,
     "objective_iterations must be >= 1"),
    (["reference", "--tasks", REACH, "--policies", "planner", "--joint-strides", "0", "--out", "out/r.csv"], OURS,
     "--joint-strides must be >= 1"),
    (["reference", "--tasks", REACH, "--policies", "planner", "--joint-strides", "--out", "out/r.csv"], OURS,
     "--joint-strides is given no values"),
    (["reference", "--tasks", REACH, "--policies", "--out", "out/r.csv"], OURS, "--policies is given no values"),
    (["exploration-probe", "--seeds", "x", "--out", "out/p.csv"], TYRO, "'x' is not a seed"),
    (["exploration-probe", "--tasks", "--out", "out/p.csv"], TYRO, "--tasks is given no values"),
    (["exploration-probe", "--episodes", "1", "--seeds", "0", "--out", "notes.txt"], OURS,
     "notes.txt exists and is not this command's table"),
    (["exploration-probe", "--episodes", "1", "--seeds", "0", "--out", "a_folder.csv"], OURS, "a_folder.csv is a folder; name a file to write"),
    (["diagnosis", "--runs", "runs", "--out", "out/summary.csv"], OURS, "no runs under runs"),
    (["evaluate", "--run", "trained/PlanarReach6-v1/dqn/seed_0", "--episodes", str(10**23)], OURS,
     "would pass 2**32"),
    (["evaluate", "--run", "evaluated"], OURS, "eval.csv exists and is not this command's table"),
    (["bench", "env", "--num-envs", "--out-dir", "out"], TYRO, "--num-envs is given no values"),
    (["bench", "env", "--anchor", "NoSuchAnchor-v1", "--out-dir", "out"], TYRO, "is no registered ManiSkill task"),
    (["bench", "learner", "--threads", "-1", "--out-dir", "out"], TYRO, "LearnerBenchConfig.threads=-1"),
    (["bench", "learner", "--channels", "0", "--out-dir", "out"], TYRO, "LearnerBenchConfig.channels=0"),
    (["bench", "collect", "--episodes", "1", "--out-dir", "out"], TYRO, "num_envs=5 must divide episodes=1"),
    # the dispatcher
    (["trian"], OURS, "unknown command 'trian'"),
    # found by a second independent trial (417 cases)
    (["run", *TRAIN, "--seed", "\uff13"], OURS, "'\uff13' is written with digits other than 0-9"),
    (["run", *TRAIN, "--seed", "\u0663"], OURS, "'\u0663' is written with digits other than 0-9"),
    (["run", *TRAIN, "--dqn.n-step", "100"], TYRO, "dqn.n_step=100 is above steps_per_episode=10"),
    (["run", *TRAIN, "--reference", "reference_twice.csv"], OURS,
     "line 3: a second row of PlanarReach6-v1 random (the first on line 2)"),
    (["reference", "--tasks", REACH, "--policies", "random", "--random-episodes", "2", "--seed", "-1", "--out",
      "out/r.csv"], OURS, "seed=-1 with 5 episodes: the episode seeds must lie in [0, 2**32)"),
    (["reference", "--tasks", REACH, "--policies", "random", "--random-episodes", str(10**12), "--out", "out/r.csv"],
     OURS, "seed=0 with 1000000000000 episodes"),
    (["reference", "--tasks", REACH, "--policies", "random", "--out", "/dev/full"], OURS,
     "/dev/full is a device; name a file to write"),
    (["sweep", "--tasks", REACH, REACH, "--algos", "dqn", "--seeds", "0", "--out-root", "out"], TYRO,
     "--tasks names PlanarReach6-v1 more than once"),
    (["sweep", "--tasks", REACH, "--algos", "dqn", "dqn", "--seeds", "0", "--out-root", "out"], TYRO,
     "--algos names dqn more than once"),
    (["tune", "--algo", "dqn", "--trials", "1", "--iterations", "1", "--objective-iterations", "1", "--out-root",
      "notes.txt"], OURS,
     "notes.txt: a file is in the way of a folder this command makes there"),
    (["bench", "env", "--num-envs", "1", "0", "--out-dir", "out"], TYRO, "EnvBenchConfig.num_envs=[1, 0]: must be >= 1"),
    (["bench", "env", "--steps", "0", "--out-dir", "out"], TYRO, "EnvBenchConfig.steps=0: must be >= 1"),
    (["bench", "collect", "--repeats", "0", "--out-dir", "out"], TYRO, "CollectBenchConfig.repeats=0"),
    (["bench", "collect", "--num-workers", "2", "-1", "--out-dir", "out"], TYRO, "CollectBenchConfig.num_workers=[2, -1]: must be >= 0"),
    (["bench", "cloth", "--envs", "0"], TYRO, "ClothBenchConfig.envs=[0]: must be >= 1"),
    (["bench", "cloth", "--reps", "0"], TYRO, "ClothBenchConfig.reps=0"),
    (["bench", "visibility", "--random-poses", "0", "--out-dir", "out"], TYRO, "VisibilityBenchConfig.random_poses=0"),
    (["bench", "learner", "--steps", "0", "--out-dir", "out"], TYRO, "LearnerBenchConfig.steps=0"),
]


@pytest.mark.parametrize("argv, code, fragment", FLAG_CASES, ids=[" ".join(c[0])[:90] for c in FLAG_CASES])
def test_a_bad_command_line_is_refused_in_one_line(workspace, argv, code, fragment, capsys, monkeypatch):
    monkeypatch.chdir(workspace)
    before = snapshot(workspace, workspace / "out")
    outcome = invoke(argv, capsys, monkeypatch)
    shutil.rmtree(workspace / "out", ignore_errors=True)
    assert outcome.code == code, outcome.message
    assert "Traceback" not in outcome.message and fragment in flat(outcome.message), outcome.message
    if code == OURS:
        assert "\n" not in outcome.message.strip(), outcome.message
    assert snapshot(workspace, workspace / "out") == before, "a file outside the command's output changed"


# --- corrupted run folders ----------------------------------------------------------------
def _rewrite_metrics(edit):
    def corrupt(run: Path) -> None:
        lines = (run / "metrics.csv").read_text().splitlines()
        (run / "metrics.csv").write_text("\n".join(edit(lines)) + "\n")
    return corrupt


def _cell(column: str, value: str, line: int = -1):
    def edit(lines):
        header = next(csv.reader([lines[0]]))
        cells = next(csv.reader([lines[line]]))
        cells[header.index(column)] = value
        lines[line] = ",".join(cells)
        return lines
    return _rewrite_metrics(edit)


def _record(change):
    def corrupt(run: Path) -> None:
        path = run / "config.json"
        path.write_text(change(path.read_text()))
    return corrupt


def _record_field(key, value):
    return _record(lambda text: json.dumps(json.loads(text) | {key: value}))


CORRUPTIONS = {  # name -> (what it does to a run folder, the file at fault, what the message says)
    "truncated line": (_rewrite_metrics(lambda ls: ls[:-1] + [ls[-1][:8]]), "metrics.csv", "wrong number of columns"),
    "missing column": (_rewrite_metrics(lambda ls: [",".join(l.split(",")[1:]) for l in ls]), "metrics.csv",
                       "no iteration column"),
    "text cell": (_cell("train_return_mean", "high"), "metrics.csv", "train_return_mean is 'high', not a finite number"),
    "blank cell": (_cell("samples", ""), "metrics.csv", "samples is blank"),
    "blank greedy return": (_cell("greedy_return", ""), "metrics.csv", "greedy_return blank"),
    "nan cell": (_cell("greedy_return", "nan"), "metrics.csv", "greedy_return is 'nan'"),
    "inf cell": (_cell("wall_seconds", "inf"), "metrics.csv", "wall_seconds is 'inf'"),
    "extra row": (_rewrite_metrics(lambda ls: ls + ["3,450" + ls[-1][ls[-1].index(",", 2):]]), "metrics.csv",
                  "3 rows, but config.json asks for 2 iterations"),
    "missing row": (_rewrite_metrics(lambda ls: [ls[0], ls[2]]), "metrics.csv", "iteration '2' where 1 belongs"),
    "samples that do not grow": (_cell("samples", "150"), "metrics.csv", "samples 150 do not grow"),
    "a column twice": (_rewrite_metrics(lambda ls: [l + "," + l.split(",")[0] for l in ls]), "metrics.csv",
                       "a column appears twice (iteration)"),
    "empty metrics": (lambda run: (run / "metrics.csv").write_text(""), "metrics.csv", "empty, not even a header"),
    "binary metrics": (lambda run: (run / "metrics.csv").write_bytes(b"\xff\xfe\x00" * 50), "metrics.csv",
                       "unreadable"),
    "missing metrics": (lambda run: (run / "metrics.csv").unlink(), "metrics.csv", "no such file"),
    "a file for a run folder": (lambda run: (shutil.rmtree(run), run.write_text("my notes")), "seed_1",
                                "is a file, not a run folder"),
    "missing config.json": (lambda run: (run / "config.json").unlink(), "config.json", "no such file"),
    "invalid JSON": (_record(lambda text: text[:-5]), "config.json", "not a run's record (JSONDecodeError"),
    "JSON list": (_record(lambda text: "[1, 2]"), "config.json", "a JSON list, not an object"),
    "no iterations": (_record(lambda text: json.dumps({k: v for k, v in json.loads(text).items() if k != "iterations"})),
                      "config.json", "not a run's record (no iterations)"),
    "iterations as text": (_record_field("iterations", "2"), "config.json", "iterations is '2', not a whole number"),
    "zero iterations": (_record_field("iterations", 0), "config.json", "iterations is 0, not a whole number >= 1"),
    "negative eval episodes": (_record_field("eval_episodes", -1), "config.json", "eval_episodes is -1"),
    "task not a name": (_record_field("task", 7), "config.json", "task is 7, no task of this version"),
    "a copied seed": (_record_field("seed", 0), "config.json", "records seed 0 of PlanarReach6-v1 dqn"),
    "a moved seed": (_record_field("seed", 7), "config.json",
                     "records seed 7 of PlanarReach6-v1 dqn, but the folder lies at PlanarReach6-v1/dqn/seed_1"),
    "a record of another task": (_record_field("task", "PlanarReach15-v1"), "config.json",
                                 "records seed 1 of PlanarReach15-v1 dqn, but the folder lies at PlanarReach6-v1/dqn"),
    "a record of another algorithm": (_record_field("algo", "ddpp"), "config.json",
                                      "records seed 1 of PlanarReach6-v1 ddpp, but the folder lies at"),
    "a linked metrics.csv": (lambda run: ((run / "metrics.csv").unlink(),
                                          (run / "metrics.csv").symlink_to(run.parent / "seed_0" / "metrics.csv")),
                             "metrics.csv", "seed_0's (a link), not another run"),
    "agent_obs against its protocol": (_record_field("protocol", "paper") and _record(lambda text: json.dumps(
        json.loads(text) | {"protocol": "paper", "agent_obs": "joint_angles"})), "config.json",
        "agent_obs is 'joint_angles', but protocol 'paper' observes 'pixels'"),
    "seed as a list": (_record_field("seed", [1]), "config.json", "seed is [1], not a whole number"),
    "protocol as a number": (_record_field("protocol", 3), "config.json", "protocol is 3, not a text"),
    "unknown protocol": (_record_field("protocol", "mine"), "config.json", "protocol is 'mine', none of"),
    "machine as text": (_record_field("machine", "x"), "config.json", "machine is 'x', not a JSON object"),
    "machine null": (_record_field("machine", None), "config.json", "machine is None, not a JSON object"),
    "hardware a number": (_record_field("hardware", 5), "config.json", "hardware is 5, not a text"),
    "commit a number": (_record_field("commit", 1234), "config.json", "commit is 1234, not a text"),
    "unknown task": (_record_field("task", "Foo-v1"), "config.json", "task is 'Foo-v1', no task of this version"),
    "look-alike task": (_record_field("task", "PlanarReach6-v1\u200b"), "config.json", "no task of this version"),
    "unknown algo": (_record_field("algo", "foo"), "config.json", "algo is 'foo', no algorithm"),
    "huge return": (_cell("greedy_return", "1e308"), "metrics.csv", "greedy_return is 1e308, beyond any run's"),
    "a return no episode can reach": (_cell("greedy_return", "0.5"), "metrics.csv",
                                      "greedy_return is 0.5, beyond what 30 steps of PlanarReach6-v1's reward can sum "
                                      "to ([-63, 0])"),
    "a training return below the worst": (_cell("train_return_mean", "-70", line=1), "metrics.csv",
                                          "line 2: train_return_mean is -70, beyond what 30 steps"),
    "negative counter": (_cell("gradient_steps", "-3"), "metrics.csv", "gradient_steps is -3, not a whole number"),
    "fractional counter": (_cell("gradient_steps", "3.5"), "metrics.csv", "gradient_steps is 3.5, not a whole number"),
    "negative time": (_cell("wall_seconds", "-5"), "metrics.csv", "wall_seconds is -5, not a time >= 0"),
    "a negative spread": (_cell("train_return_std", "-3"), "metrics.csv", "train_return_std is -3, outside [0, inf)"),
    "a negative distance": (_cell("train_min_l1_dist", "-50"), "metrics.csv", "train_min_l1_dist is -50, outside [0, inf)"),
    "a success rate of 7": (_cell("greedy_final_success", "7"), "metrics.csv", "greedy_final_success is 7, outside [0, 1]"),
    "samples beyond the schedule": (_cell("samples", "99999"), "metrics.csv",
                                    "samples 99999 are more than 2 iteration(s) of 150 steps"),
    "JSON nested too deep": (_record(lambda text: "[" * 100_000 + "]" * 100_000), "config.json",
                             "not a run's record (RecursionError"),
    "NaN in the record": (_record(lambda text: text[:-1] + ', "dqn": {"gamma": NaN}}'), "config.json",
                          "NaN is not a number a run records"),
    "a pipe for metrics.csv": (lambda run: ((run / "metrics.csv").unlink(), os.mkfifo(run / "metrics.csv")),
                               "metrics.csv", "is a named pipe, not a file"),
    "a pipe for config.json": (lambda run: ((run / "config.json").unlink(), os.mkfifo(run / "config.json")),
                               "config.json", "is a named pipe, not a file"),
}


@pytest.mark.parametrize("reader", ["leaderboard", "diagnosis"])
@pytest.mark.parametrize("kind", list(CORRUPTIONS))
def test_a_corrupted_run_is_skipped_saying_why_and_never_averaged(workspace, tmp_path, reader, kind, capsys,
                                                                   monkeypatch):
    corrupt, file, fragment = CORRUPTIONS[kind]
    runs = tmp_path / "runs"
    base = runs / "expt" if reader == "diagnosis" else runs
    for seed in range(3):
        write_run(base, seed, [-10.0, -9.0 + seed / 10])
    bad = base / REACH / "dqn" / "seed_1"
    corrupt(bad)
    out = tmp_path / "out"
    argv = (["leaderboard", "--runs", str(runs), "--out", str(out), "--no-plots", "--bootstrap-reps", "100"]
            if reader == "leaderboard" else ["diagnosis", "--runs", str(runs), "--out", str(out / "summary.csv")])
    before = snapshot(tmp_path, out)
    outcome = invoke(argv, capsys, monkeypatch)
    assert outcome.code == SKIPS and "Traceback" not in outcome.message, outcome.message
    [line] = [l for l in outcome.message.splitlines() if l.startswith("skipped: ")]
    assert line.startswith(f"skipped: {bad}: {file}: ") and fragment in line, line
    table = read_csv(out / ("leaderboard.csv" if reader == "leaderboard" else "summary.csv"))
    assert [int(r["seeds"]) for r in table] == [2]  # the intact seeds, the corrupted one never averaged
    (listed,) = read_csv(out / ("leaderboard_skipped.csv" if reader == "leaderboard" else "summary_skipped.csv"))
    assert (listed["run"], listed["file"]) == (str(bad), file)
    assert snapshot(tmp_path, out) == before


RESUMES = {  # what is done to a trained run's folder -> (exit status, what is said)
    "empty checkpoint": (lambda run: (run / "checkpoint.pt").write_bytes(b""), OURS, "is corrupt or not a ddpp-bench"),
    "truncated checkpoint": (lambda run: (run / "checkpoint.pt").write_bytes((run / "checkpoint.pt").read_bytes()[:999]),
                             OURS, "is corrupt or not a ddpp-bench checkpoint"),
    "text checkpoint": (lambda run: (run / "checkpoint.pt").write_text("not a checkpoint"), OURS, "is corrupt"),
    "other settings": (_record_field("seed", 0), OURS, "--resume"),  # placeholder replaced below
    "truncated metrics": (_rewrite_metrics(lambda ls: [ls[0], ls[1][:5]]), SKIPS,
                          "wrong number of columns; the file is not a ddpp-bench run's metrics; repaired from the checkpoint"),
    "lost metrics": (lambda run: (run / "metrics.csv").unlink(), SKIPS, "no such file; repaired from the checkpoint"),
    "metrics of another run": (_cell("train_return_mean", "99.0"), SKIPS,
                               "holds 1 row(s) that are not the checkpoint's 1; repaired from the checkpoint"),
    "lost config.json": (lambda run: (run / "config.json").unlink(), SKIPS, "restored from the checkpoint's copy"),
    "invalid config.json": (_record(lambda text: text[:10]), OURS, "config.json: not a run's record"),
}
RESUMES["other settings"] = (lambda run: None, OURS, "already holds a checkpoint; pass --resume")


def _checkpoint(edit):
    def damage(run: Path) -> None:
        import torch

        state = torch.load(run / "checkpoint.pt", weights_only=False)
        edit(state)
        torch.save(state, run / "checkpoint.pt")
    return damage


CHECKPOINT_FAULTS = {  # a checkpoint edit -> what the refusal says
    "no agent config": (lambda s: s["agent"].pop("config"), "an agent state without config"),
    "agent None": (lambda s: s.update(agent=None), "its agent is NoneType"),
    "no identity": (lambda s: s.pop("identity"), "its identity is NoneType"),
    "negative iteration": (lambda s: s.update(iteration=-1), "1 metric rows for -1 iterations done"),
    "iteration as text": (lambda s: s.update(iteration="1"), "its iteration is str"),
    "iteration past its rows": (lambda s: s.update(iteration=99), "1 metric rows for 99 iterations done"),
    "no metrics": (lambda s: s.pop("metrics"), "its metrics is NoneType"),
    "nan metrics": (lambda s: s["metrics"][0].update(greedy_return=float("nan")), "not finite numbers"),
    "wall as text": (lambda s: s.update(wall_seconds="x"), "its wall_seconds is str"),
    "format 2": (lambda s: s.update(format=2), "format 2, not 1"),
    "net of another shape": (lambda s: s["agent"]["net"].update({k: v[:1] for k, v in s["agent"]["net"].items()}),
                             "does not hold this run's agent"),
}
for name, (edit, fragment) in CHECKPOINT_FAULTS.items():
    RESUMES[f"checkpoint: {name}"] = (_checkpoint(edit), OURS, fragment)


@pytest.mark.parametrize("kind", list(RESUMES))
def test_a_resume_repairs_from_the_checkpoint_or_refuses_saying_which(workspace, tmp_path, kind, capsys, monkeypatch):
    damage, code, fragment = RESUMES[kind]
    shutil.copytree(workspace / "trained", tmp_path / "trained")
    run = tmp_path / "trained" / REACH / "dqn" / "seed_0"
    damage(run)
    monkeypatch.chdir(tmp_path)
    args = [*TRAIN[:-1], "trained", "--iterations", "2", "--dqn.learning-starts", "8", "--dqn.batch-size", "8"]
    args += [] if kind == "other settings" else ["--resume"]
    outcome = invoke(["run", *args], capsys, monkeypatch)
    assert outcome.code == code and "Traceback" not in outcome.message, outcome.message
    assert fragment in outcome.message, outcome.message
    if code == SKIPS:  # repaired: the run went on to its second iteration
        assert len(read_csv(run / "metrics.csv")) == 2 and json.loads((run / "config.json").read_text())["starts"]
    if kind.startswith("checkpoint: "):  # evaluate refuses the same checkpoint
        outcome = invoke(["evaluate", "--run", str(run), "--episodes", "1", "--sim-backend", "cpu"], capsys, monkeypatch)
        assert outcome.code == OURS and fragment in outcome.message and "\n" not in outcome.message, outcome.message


def test_a_run_whose_record_names_no_commit_is_diagnosed(workspace, tmp_path, capsys, monkeypatch):
    run = write_run(tmp_path / "diag" / "expt", 0, [-10.0, -9.0])
    _record(lambda text: json.dumps({k: v for k, v in json.loads(text).items() if k != "commit"}))(run)
    outcome = invoke(["diagnosis", "--runs", str(tmp_path / "diag"), "--out", str(tmp_path / "s.csv")], capsys,
                     monkeypatch)
    assert outcome.code == 0 and read_csv(tmp_path / "s.csv")[0]["commits"] == "unrecorded"


def test_the_cli_page_states_the_limits_the_code_enforces():
    from ddpp_bench.agents.configs import ETA_RANGE
    from ddpp_bench.memory_budget import CPU_ENV_BYTES

    page = flat((Path(__file__).resolve().parent.parent / "docs" / "cli.md").read_text())
    assert f"seeds lie in 0..{MAX_SEED}" in page
    assert f"envs ({CPU_ENV_BYTES // 2**20} MiB each)" in page
    assert f"η lies in [{ETA_RANGE[0]:g}, {ETA_RANGE[1]:g}]" in page


def test_a_resume_with_another_thread_count_says_so(tmp_path, capsys):
    import dataclasses

    from ddpp_bench.run_record import with_threads

    cfg = RunConfig(task=REACH, algo="dqn", out_root=tmp_path)
    cfg.run_dir.mkdir(parents=True)
    (cfg.run_dir / "config.json").write_text(json.dumps(dict(task=REACH, algo="dqn", iterations=14, torch_threads=2)))
    assert with_threads(cfg).torch_threads == 2 and capsys.readouterr().out == ""  # the recorded count kept
    assert with_threads(dataclasses.replace(cfg, torch_threads=1)).torch_threads == 1
    assert "resumed with 1 torch threads where it started with 2" in capsys.readouterr().out
