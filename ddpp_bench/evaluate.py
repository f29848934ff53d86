"""Greedy evaluation of a trained run, optionally with videos.

``python -m ddpp_bench.evaluate --run runs/PlanarReach6-v1/duel_ddpp/seed_0 --episodes 5 [--video]``

Loads the run's config.json and checkpoint, plays ``episodes`` greedy episodes (env seeds
disjoint from training's, or with ``--seeds-of`` those of an in-training evaluation), prints the
returns and writes ``eval.csv`` in the run folder; ``--video`` records the episodes with
ManiSkill's RecordEpisode (the task's 512x512 human-view camera) under ``<run>/videos/`` (moved
in once the evaluation ends: an interrupted one leaves no partial video) and logs them to the
run's TensorBoard events (greedy_video/<name>, at the checkpoint's sample count).
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from ddpp_bench.agents import make_agent
from ddpp_bench.envs import make_env
from ddpp_bench.io import atomic_write_csv, check_own_table
from ddpp_bench.rollout import evaluate_greedy, evaluation_seed_base, resolve_device
from ddpp_bench.run_folder import RunFolder, load_agent
from ddpp_bench.run_record import load_run_config
from ddpp_bench.choices import SimBackend
from ddpp_bench.tasks import task_class
from ddpp_bench.cli import command

EVAL_SEED = 2_000_000  # disjoint from the training and per-iteration evaluation seeds
EVAL_FIELDS = ["episode", "greedy_return"]


@dataclass
class EvalConfig:
    run: Path
    """Run folder (holds config.json and checkpoint.pt)."""
    episodes: int = 5
    """Greedy episodes to play."""
    video: bool = False
    """Record the episodes as mp4 under <run>/videos/ (single env, CPU or GPU backend)."""
    seeds_of: tuple[int, int] | None = None
    """(iteration, evaluation episodes per iteration): play the env seeds that a run of this seed
    drew for its greedy evaluation after that iteration (from 1) when it evaluated that many
    episodes an iteration, instead of seeds of evaluate's own. E.g. the last iteration and the
    run's own count repeat the evaluation its metrics.csv records; another count plays another
    run's episodes (the cloth's placements), so two checkpoints meet the same ones."""
    sim_backend: SimBackend = "auto"


def evaluate(cfg: EvalConfig) -> list[float]:
    if cfg.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {cfg.episodes}")
    if cfg.seeds_of is not None and min(cfg.seeds_of) < 1:
        raise SystemExit(f"--seeds-of takes an iteration and an episode count, both >= 1, got {cfg.seeds_of}")
    run_cfg = load_run_config(cfg.run)
    folder = RunFolder(run_cfg, cfg.run)
    if not folder.checkpoint.exists():
        raise SystemExit(f"{cfg.run} has no checkpoint to evaluate")
    state = folder.load_state()  # refused before the (slow) env is built if other settings made it
    if cfg.seeds_of is not None and cfg.seeds_of[0] > run_cfg.iterations:
        raise SystemExit(f"--seeds-of: iteration {cfg.seeds_of[0]} is past the run's last, {run_cfg.iterations} "
                         f"(its config.json)")
    first_seed = EVAL_SEED if cfg.seeds_of is None else evaluation_seed_base(run_cfg.seed, cfg.seeds_of[0] - 1,
                                                                             cfg.seeds_of[1])
    if first_seed + cfg.episodes > 2**32:
        raise SystemExit(f"--episodes {cfg.episodes}" + (f" with --seeds-of {cfg.seeds_of[0]} {cfg.seeds_of[1]}"
                                                         if cfg.seeds_of else "")
                         + f": episode seeds from {first_seed} would pass 2**32, what ManiSkill's RandomState takes")
    check_own_table(Path(cfg.run) / "eval.csv", EVAL_FIELDS)
    torch.set_num_threads(run_cfg.torch_threads)
    device = resolve_device(run_cfg.device)
    video_dir = Path(cfg.run) / "videos" if cfg.video else None
    metrics = task_class(run_cfg.task).episode_metrics
    print(f"{cfg.run}: playing {cfg.episodes} greedy episode(s) of {run_cfg.steps_per_episode} steps", flush=True)
    staged = StagedVideos(video_dir)
    with staged as recording:
        env = make_env(run_cfg.task, num_envs=1, seed=run_cfg.seed, sim_backend=cfg.sim_backend, video_dir=recording,
                       agent_obs=run_cfg.agent_obs)
        try:
            agent = make_agent(run_cfg.algo, env.obs_shape, env.num_actions, run_cfg.agent_config(), device,
                               run_cfg.seed)
            load_agent(agent, state, folder.checkpoint)
            iteration = state["iteration"]
            [(returns, finals)] = evaluate_greedy(env, [agent], [first_seed], cfg.episodes, run_cfg.steps_per_episode,
                                                  metrics)
        finally:
            env.close()  # writes the last video
    if video_dir is not None:
        samples = iteration * run_cfg.episodes_per_iteration * run_cfg.steps_per_episode
        for video in staged.published:
            folder.log_video(video, samples)
        folder.close()
    std = statistics.pstdev(returns)
    # Named for what it measures: these episodes, not the run's own evaluation (metrics.csv's
    # greedy_return, the mean of each iteration's eval_episodes, which the leaderboard reports).
    print(f"{run_cfg.task} {run_cfg.algo} seed {run_cfg.seed} after {iteration} iterations: greedy return "
          f"{statistics.mean(returns):.3f} ± {std:.3f} over {len(returns)} episode(s) of episode seeds "
          f"{first_seed}-{first_seed + len(returns) - 1}; "
          + ", ".join(f"final {m} {finals[m]:.4f}" for m in metrics), flush=True)  # before a write can fail
    if video_dir is not None:
        print(f"videos in {video_dir}/")
    rows = [dict(episode=i, greedy_return=round(r, 6)) for i, r in enumerate(returns)]
    atomic_write_csv(Path(cfg.run) / "eval.csv", rows, EVAL_FIELDS)
    return returns


class StagedVideos:
    """Where RecordEpisode records (``with StagedVideos(video_dir) as recording``): a hidden
    folder in ``video_dir``, whose mp4s move into ``video_dir`` only once the block ends without
    an error, each under the next number free there (RecordEpisode's names), never over another
    video; ``published`` lists them. Interrupted, the folder goes and no partial video stays. With
    no ``video_dir``, nothing is recorded (None)."""

    def __init__(self, video_dir: Path | None):
        self.video_dir, self.staging, self.published = video_dir, None, []

    def __enter__(self) -> Path | None:
        if self.video_dir is not None:
            self.video_dir.mkdir(parents=True, exist_ok=True)
            for stale in self.video_dir.glob(".recording-*"):  # left by a process killed outright
                pid = stale.name.split("-")[1]
                if pid.isdigit() and not _alive(int(pid)):
                    shutil.rmtree(stale, ignore_errors=True)
            self.staging = Path(tempfile.mkdtemp(prefix=f".recording-{os.getpid()}-", dir=self.video_dir))
        return self.staging

    def __exit__(self, kind, error, trace) -> None:
        try:
            if self.staging is not None and kind is None:
                taken = {int(p.stem) for p in self.video_dir.glob("*.mp4") if p.stem.isdigit()}
                number = max(taken, default=-1) + 1
                for video in sorted(self.staging.glob("*.mp4"), key=lambda p: (len(p.stem), p.stem)):  # 0, 1, .., 10
                    while True:
                        target = self.video_dir / f"{number}.mp4"
                        number += 1
                        try:
                            os.link(video, target)  # fails on an existing name: a video is never replaced
                            break
                        except FileExistsError:
                            continue
                    self.published.append(target)
        finally:
            if self.staging is not None:
                shutil.rmtree(self.staging, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's
        return True
    return True


@command
def main() -> None:
    evaluate(tyro.cli(EvalConfig))


if __name__ == "__main__":
    main()
