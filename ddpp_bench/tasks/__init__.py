"""Importing this package registers the ddpp-bench tasks with ManiSkill (and gymnasium).

``TaskId`` names every task a CLI accepts; ``task_class(task_id)`` is its registered class,
which carries the facts the training loop needs (``paper_iterations``, ``deterministic``, ...:
see :class:`DiscreteTaskEnv`)."""

from __future__ import annotations

from mani_skill.utils.registration import REGISTERED_ENVS

from ddpp_bench.choices import TaskId, check_choice
from ddpp_bench.tasks.common import DiscreteTaskEnv
from ddpp_bench.tasks.flip_cloth import FlipClothEnv
from ddpp_bench.tasks.planar_reach import (PlanarReach6Env, PlanarReach6PrintedEnv, PlanarReach15Env,
                                           PlanarReach15PrintedEnv, PlanarReachBatch, PlanarReachEnv)


def task_class(task_id: str) -> type[DiscreteTaskEnv]:
    """The registered class of ddpp-bench task ``task_id``; a ValueError names the valid ids."""
    return REGISTERED_ENVS[check_choice(task_id, TaskId, "task")].cls


__all__ = ["DiscreteTaskEnv", "FlipClothEnv", "PlanarReachBatch", "PlanarReachEnv", "PlanarReach6Env", "PlanarReach15Env",
           "PlanarReach6PrintedEnv", "PlanarReach15PrintedEnv", "TaskId",
           "task_class"]
