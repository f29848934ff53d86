"""Does every move show? The share of non-zero reaching actions that leave the image unchanged.

``python -m ddpp_bench.bench visibility`` counts, from the start pose and from ``random_poses``
poses reached by 30 random actions each, the non-zero joint increments after which the agent's
84x84 observation is bit-identical (an invisible move), and the zero increments after which it
is not (a bug); writes ``results/bench/visibility.csv``. PlanarReach v0 (SAPIEN's top camera)
against v1 (the drawn view) is the reason v1 exists.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import ddpp_bench.tasks  # noqa: F401  (registers the tasks)
from ddpp_bench.tasks import TaskId, task_class
from ddpp_bench.io import atomic_write_csv, check_replaceable, git_commit
from ddpp_bench.tasks.planar_reach import EPISODE_STEPS, INCREMENTS
from ddpp_bench.cli import check_counts

FIELDS = ["task", "poses", "nonzero_moves", "invisible_moves", "invisible_share", "zero_moves_that_changed_the_image",
          "commit"]


@dataclass
class VisibilityBenchConfig:
    tasks: list[TaskId] = field(default_factory=lambda: ["PlanarReach6-v0", "PlanarReach6-v1",
                                                      "PlanarReach15-v0", "PlanarReach15-v1"])
    """Reaching tasks to check."""
    random_poses: int = 10
    """Poses besides the start pose, each reached by 30 random actions."""
    seed: int = 0
    out_dir: Path = Path("runs/bench")

    def __post_init__(self) -> None:
        check_counts(self, "random_poses")


def random_poses(n_links: int, count: int, seed: int) -> list[torch.Tensor]:
    """The start pose (all zeros) and ``count`` poses reached by 30 random actions each."""
    rng = np.random.default_rng(seed)
    poses = [torch.zeros(1, n_links)]
    for _ in range(count):
        q = torch.zeros(1, n_links)
        for a in rng.integers(len(INCREMENTS) * n_links, size=EPISODE_STEPS):
            q[0, a // len(INCREMENTS)] += INCREMENTS[a % len(INCREMENTS)]
        poses.append(q)
    return poses


def unseen_moves(task_id: str, count: int, seed: int = 0) -> tuple[list[tuple[int, int]], list[tuple[int, int]], int]:
    """(invisible non-zero moves, zero moves that changed the image, non-zero moves tried), the
    moves as (pose index, action)."""
    task_class(task_id)  # raises on an unknown task
    env = gym.make(task_id, obs_mode="rgb", sim_backend="cpu", render_backend="cpu")
    task = env.unwrapped
    env.reset(seed=seed)

    def view(qpos):
        task.arm.set_qpos(qpos)
        (camera,) = task.get_obs()["sensor_data"].values()
        return camera["rgb"].clone()

    invisible, changed, tried = [], [], 0
    try:
        for p, q in enumerate(random_poses(task.n_links, count, seed)):
            before = view(q)
            for a in range(task.num_actions):
                moved = q.clone()
                moved[0, a // len(INCREMENTS)] += INCREMENTS[a % len(INCREMENTS)]
                same = torch.equal(view(moved), before)
                if INCREMENTS[a % len(INCREMENTS)] == 0.0:
                    changed += [] if same else [(p, a)]
                else:
                    tried += 1
                    invisible += [(p, a)] if same else []
    finally:
        env.close()
    return invisible, changed, tried


def main(cfg: VisibilityBenchConfig) -> list[dict]:
    out = cfg.out_dir / "visibility.csv"
    check_replaceable(out, [dict(task=task) for task in cfg.tasks], ("task",))
    rows = []
    for task in cfg.tasks:
        invisible, changed, tried = unseen_moves(task, cfg.random_poses, cfg.seed)
        rows.append(dict(task=task, poses=cfg.random_poses + 1, nonzero_moves=tried, invisible_moves=len(invisible),
                         invisible_share=round(len(invisible) / tried, 4),
                         zero_moves_that_changed_the_image=len(changed), commit=git_commit()))
        print(f"{task}: {len(invisible)} of {tried} non-zero moves invisible ({rows[-1]['invisible_share']:.1%}), "
              f"{len(changed)} zero moves changed the image")
    atomic_write_csv(out, rows, FIELDS)
    print(f"wrote {out}")
    return rows
