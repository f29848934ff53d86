"""Importing this package registers the ddpp-bench tasks with ManiSkill (and gymnasium).

``TaskId`` names every task a CLI accepts; ``task_class(task_id)`` is its registered class,
which carries the facts the training loop needs (``paper_iterations``, ``deterministic``, ...:
see :class:`DiscreteTaskEnv`)."""

from __future__ import annotations

from typing import Literal

from mani_skill.utils.registration import REGISTERED_ENVS

from ddpp_bench.choices import check_choice
from ddpp_bench.tasks.common import DiscreteTaskEnv
from ddpp_bench.tasks.flip_cloth import FlipClothEnv
from ddpp_bench.tasks.planar_reach import PlanarReach6Env, PlanarReach15Env, PlanarReachBatch, PlanarReachEnv

# v0 reaching ids: the same tasks seen through SAPIEN's top camera (the results under results/*-v0/).
TaskId = Literal["PlanarReach6-v1", "PlanarReach15-v1", "PlanarReach-v1",
                 "PlanarReach6-v0", "PlanarReach15-v0", "PlanarReach-v0", "FlipCloth-v0"]


def task_class(task_id: str) -> type[DiscreteTaskEnv]:
    """The registered class of ddpp-bench task ``task_id``; a ValueError names the valid ids."""
    return REGISTERED_ENVS[check_choice(task_id, TaskId, "task")].cls


__all__ = ["DiscreteTaskEnv", "FlipClothEnv", "PlanarReachBatch", "PlanarReachEnv", "PlanarReach6Env", "PlanarReach15Env", "TaskId",
           "task_class"]
