"""Checking a value against a ``Literal`` of choices: tyro does it for the CLIs; the Python API
(``make_env``, ``make_agent``, the configs) does it here, with an error that names the valid
choices. Also the choices that several layers share, here so that a CLI's flags parse without
importing torch or the simulator."""

from __future__ import annotations

from typing import Literal, get_args

TorchDevice = Literal["auto", "cpu", "cuda"]
AgentObs = Literal["pixels", "joint_angles"]
# "torch": a task's batched torch path, without a ManiSkill scene (PlanarReach-v1's), on CUDA
# where present, else the CPU.
SimBackend = Literal["auto", "cpu", "gpu", "torch"]
# Every registered task (ddpp_bench.tasks registers them). v0 reaching ids: the same tasks seen
# through SAPIEN's top camera (the results under results/*-v0/).
# The Printed ids: the reaching tasks under the paper's reward as printed (ddpp_bench.tasks.planar_reach).
TaskId = Literal["PlanarReach6-v1", "PlanarReach15-v1", "PlanarReach-v1", "PlanarReach6Printed-v1", "PlanarReach15Printed-v1",
                 "PlanarReach6-v0", "PlanarReach15-v0", "PlanarReach-v0", "FlipCloth-v0"]
# For the layers that read results without the simulator (tests/test_planar_reach.py checks both
# against the task classes): the tasks whose reward is the paper's as printed (their classes'
# default_reward_reading), and each task's schedule defaults (config.Schedule.task_defaults: the
# paper's iterations, and 1 greedy episode per evaluation where the task is deterministic, else 10).
PRINTED_REWARD_TASKS = ("PlanarReach6Printed-v1", "PlanarReach15Printed-v1")
# Every task's episode, T = 30 actions (the paper's; the tasks truncate there): the reference
# returns are sums over it, so only runs of this length are scored against them.
EPISODE_STEPS = 30
TASK_SCHEDULE_DEFAULTS = {
    **{task: dict(iterations=14, eval_episodes=1) for task in get_args(TaskId) if task.startswith("PlanarReach")},
    "FlipCloth-v0": dict(iterations=16, eval_episodes=10),
}

# Each task's one-step reward range (its class's step_reward_range), rounded outward: a run's
# returns over T steps lie within T times it, and run_record refuses a metrics.csv beyond that.
_PARENTHESISED, _PRINTED = (-2.1, 0.0), (-1.7, 0.74)
STEP_REWARD_BOUNDS = {
    **{task: _PRINTED if task in PRINTED_REWARD_TASKS else _PARENTHESISED
       for task in get_args(TaskId) if task.startswith("PlanarReach")},
    "FlipCloth-v0": (0.0, 5.0),
}


def check_choice(value, choices, what: str):
    """``value`` if it is one of the ``Literal`` type ``choices``, else a ValueError naming them."""
    valid = get_args(choices)
    if value not in valid:
        raise ValueError(f"unknown {what} {value!r}; valid: {', '.join(map(str, valid))}")
    return value
