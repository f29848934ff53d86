"""What a lockstep of runs will take, estimated from the settings before anything is allocated
(its replay memories and, on the CPU simulation, its envs), against what this machine has: a run
that cannot fit is refused in one line instead of ending in an allocator's traceback, or
swapping, hours later."""

from __future__ import annotations

import os

from ddpp_bench.agents.configs import DDPPConfig
from ddpp_bench.config import RunConfig
from ddpp_bench.task_env import resolve_backend
from ddpp_bench.tasks import task_class

# A memory slot besides its two observations (agents/memory.py): action, reward, discount,
# target(s), flags, bootstrap masks; an upper bound.
SLOT_EXTRA_BYTES = 256
JOINT_ANGLES_BYTES = 4 * 64  # float32 joint angles, up to 64 joints
# One env of the CPU simulation (a SAPIEN scene with its camera, in a worker process): measured
# at 172 MB (PlanarReach6-v1) and 251 MB (FlipCloth-v0) per env from 1 to 4 envs, here rounded up.
# The torch path's envs are a few KB each; the GPU simulation's are GPU memory (not estimated).
CPU_ENV_BYTES = 256 * 2**20


def machine_memory() -> tuple[int, int]:
    """(bytes available to a new allocation now, bytes of memory and swap in all)."""
    try:
        with open("/proc/meminfo") as f:
            info = {line.split(":")[0]: int(line.split()[1]) * 1024 for line in f}
        return info["MemAvailable"], info["MemTotal"] + info.get("SwapTotal", 0)
    except (OSError, KeyError, ValueError, IndexError):  # not Linux: free pages, physical memory
        page = os.sysconf("SC_PAGE_SIZE")
        return os.sysconf("SC_AVPHYS_PAGES") * page, os.sysconf("SC_PHYS_PAGES") * page


def slot_bytes(cfg: RunConfig) -> int:
    """Bytes of one memory slot of ``cfg``'s agent: two observations (s, s') and the rest."""
    cls = task_class(cfg.task)
    obs = JOINT_ANGLES_BYTES if cfg.agent_obs == "joint_angles" else cls.obs_channels * cls.image_size ** 2
    return 2 * obs + SLOT_EXTRA_BYTES


def check_memory(cfgs: list[RunConfig]) -> None:
    """Refuse (SystemExit naming the setting, the estimate and the limit) runs whose memories'
    preallocation exceeds this machine's memory and swap, or whose samples and envs would fill
    more than is available now. The memories are preallocated at memory_capacity slots (pages
    count once written), and each run writes at most its samples and demonstrations."""
    cfg, runs = cfgs[0], len(cfgs)  # the schedule and task are the lockstep's; the agents' settings each run's
    steps = cfg.iterations * cfg.steps_per_episode * (cfg.episodes_per_iteration + cfg.demos.episodes_per_iteration)
    per_slot = slot_bytes(cfg)
    capacities = [c.agent_config().memory_capacity for c in cfgs]
    capacity = (f"memory_capacity={capacities[0]}" if len(set(capacities)) == 1
                else f"memory_capacity={min(capacities)}..{max(capacities)}")
    reserved, filled = sum(capacities) * per_slot, sum(min(c, steps) for c in capacities) * per_slot
    group = f"--{cfg.agent_config_field}.memory-capacity"
    for c in cfgs:
        agent = c.agent_config()
        if isinstance(agent, DDPPConfig):  # its local memory holds E whole iterations, never overwritten
            needed = agent.memory_iterations * cfg.steps_per_episode * (
                cfg.episodes_per_iteration + cfg.demos.episodes_per_iteration)
            if agent.memory_capacity < needed:
                raise SystemExit(f"memory_capacity={agent.memory_capacity} is below the {needed} slots DDPP's local "
                                 f"memory holds (memory_iterations x (M + demonstrations) x T); raise {group}")
    available, total = machine_memory()
    gib = lambda n: f"{n / 2**30:.3g} GiB"  # noqa: E731
    if reserved > total:
        raise SystemExit(f"{capacity} preallocates {gib(reserved)} for {runs} run(s) "
                         f"({per_slot} bytes a slot), more than this machine's memory and swap ({gib(total)}); "
                         f"lower {group} (the runs write at most {steps} slots each)")
    envs = runs * cfg.num_envs
    env_bytes = envs * CPU_ENV_BYTES if resolve_backend(cfg.sim_backend, envs) == "cpu" else 0
    if filled + env_bytes > available:
        envs_text = f" and their {envs} CPU envs {gib(env_bytes)}" if env_bytes else ""
        raise SystemExit(f"the replay memories of {runs} run(s) would fill {gib(filled)} (up to "
                         f"{min(max(capacities), steps)} slots of {per_slot} bytes each){envs_text}, more than the "
                         f"{gib(available)} available now; lower {group} or --num-envs, or train fewer seeds at once")
