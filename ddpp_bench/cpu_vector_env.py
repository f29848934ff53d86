"""``num_envs`` CPU envs of a task spread over this process and worker processes, one core each.

ManiSkill's CPU backend simulates one env per scene; ``make_env(..., num_envs > 1)`` on the CPU
builds this (see ``ddpp_bench.envs`` for the interface).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback

import numpy as np
import torch

from ddpp_bench.observations import observation_dtype
from ddpp_bench.task_env import ManiSkillTaskEnv, TaskEnv
from ddpp_bench.tasks.common import validate_discrete_actions


def _to_numpy(batch: list[tuple]) -> tuple:
    """Concatenate per-env results (tensors, or dicts of tensors) along the env axis, as numpy:
    numpy pickles through a pipe as plain bytes, torch tensors as shared-memory handles."""
    out = []
    for parts in zip(*batch):
        if isinstance(parts[0], dict):
            out.append({k: torch.cat([p[k] for p in parts]).numpy() for k in parts[0]})
        else:
            out.append(torch.cat(parts).numpy())
    return tuple(out)


def _serve(envs: list[ManiSkillTaskEnv], command: str, data) -> tuple:
    """Run one command on a share of single-env CPU envs (in a worker, or in the main process)."""
    if command == "reset":  # data: [(index within the share, episode seed or None), ...]
        return _to_numpy([envs[i].reset(seed=seed) for i, seed in data])
    if command == "step":  # data: one action per env of the share
        return _to_numpy([env.step(torch.tensor([int(a)])) for env, a in zip(envs, data)])
    raise ValueError(f"unknown command {command!r}")


def _cpu_worker(conn, task_id: str, task_kwargs: dict, count: int, core: int | None):
    """Worker process: holds ``count`` single-env CPU envs and runs commands on them. Replies
    ("ok", payload) or ("error", traceback), which the main process raises."""
    # One core per worker: pinned, rendering in its own thread (lavapipe's LP_NUM_THREADS=0) and
    # with one torch thread, a worker steps the reaching task ~1.6x faster than when the threads
    # of lavapipe and torch and the scheduler move work between the cores.
    torch.set_num_threads(1)
    os.environ.setdefault("LP_NUM_THREADS", "0")
    if core is not None:
        os.sched_setaffinity(0, {core})
    try:
        envs = [ManiSkillTaskEnv(task_id, 1, 0, "cpu", **task_kwargs) for _ in range(count)]
        conn.send(("ok", None))
    except Exception:
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            command, data = conn.recv()
        except EOFError:  # the main process is gone
            break
        if command == "close":
            break
        try:
            conn.send(("ok", _serve(envs, command, data)))
        except Exception:
            conn.send(("error", traceback.format_exc()))
    for env in envs:
        env.close()
    conn.close()


def _usable_cores() -> list[int | None]:
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return [None] * (os.cpu_count() or 1)  # no affinity API (macOS): unpinned workers


def default_cpu_workers(num_envs: int) -> int:
    """One worker per core besides the main process's: more processes than cores only add
    context switches to a ~1 ms step (results/bench/collect_*_cpu.csv)."""
    return max(0, min(num_envs - 1, len(_usable_cores()) - 1))


class CPUVectorTaskEnv(TaskEnv):
    """``num_envs`` CPU ManiSkill envs in contiguous shares: share 0 in this process, shares
    1..num_workers in spawn-context worker processes, one core each. A step sends the workers
    their actions first, steps share 0 meanwhile, then gathers the workers' results.

    Why not gymnasium's AsyncVectorEnv (one process per env, which this replaced): on the 2-core
    machine it collected an iteration 1.34x faster than one env played 5 times, this layout
    1.78x (``python -m ddpp_bench.bench collect``, results/bench/collect_*_cpu.csv and the README's
    benchmark table). A ~1 ms step is dominated by inter-process traffic and context switches:
    so one process per core, not per env; the main process steps its own share while the workers
    step theirs; results travel as numpy bytes (not torch's shared-memory handles)."""

    def __init__(self, task_id: str, num_envs: int, seed: int, num_workers: int | None = None, **task_kwargs):
        super().__init__(task_id, num_envs, seed, "cpu")
        self.num_workers = default_cpu_workers(num_envs) if num_workers is None else num_workers
        if not isinstance(self.num_workers, int) or not 0 <= self.num_workers < num_envs:
            raise ValueError(f"num_workers must be an integer in 0..num_envs-1={num_envs - 1}, got {num_workers!r}")
        # Sizes differ by at most one, the main process's share (which also runs the agent) the smaller.
        shares = self.num_workers + 1
        sizes = [num_envs // shares + (0 < s <= num_envs % shares) for s in range(shares)]
        self._bounds = [int(b) for b in np.cumsum([0] + sizes)]
        ctx = mp.get_context("spawn")
        self._conns, self._procs, self._local, self._closed = [], [], [], False
        cores = _usable_cores()
        for w, size in enumerate(sizes[1:]):
            parent, child = ctx.Pipe()
            core = cores[-1 - w % len(cores)]  # from the last core down; the main process usually runs on core 0
            proc = ctx.Process(target=_cpu_worker, args=(child, task_id, task_kwargs, size, core), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        try:
            self._local = [ManiSkillTaskEnv(task_id, 1, 0, "cpu", **task_kwargs) for _ in range(sizes[0])]
            self._collect(range(1, self.num_workers + 1))  # the workers' start-up replies
        except BaseException:
            self.close()
            raise
        self._set_shapes(self._local[0].num_actions, self._local[0].obs_shape)
        self._obs = torch.zeros((num_envs, *self.obs_shape), dtype=observation_dtype(self.obs_shape))

    def _share_range(self, share: int) -> range:
        return range(self._bounds[share], self._bounds[share + 1])

    def _collect(self, shares) -> dict[int, tuple]:
        """The replies of the given workers' shares; raises, naming every worker that failed."""
        replies, errors = {}, []
        for share in shares:
            try:
                status, payload = self._conns[share - 1].recv()
            except EOFError:
                status, payload = "error", "the process died (see its stderr above)"
            if status == "ok":
                replies[share] = payload
            else:
                errors.append(f"CPU worker {share} of {self.task_id} failed:\n{payload}")
        if errors:
            self.close()
            raise RuntimeError("\n".join(errors))
        return replies

    def _exchange(self, requests) -> dict[int, tuple]:
        """Send each (share, command, data) of ``requests`` as it is produced, then collect the
        replies by share. Share 0 runs at once in this process, so it should come last."""
        sent, local = [], {}
        try:
            for share, command, data in requests:
                if share:
                    sent.append(share)
                    try:
                        self._conns[share - 1].send((command, data))
                    except (BrokenPipeError, ConnectionResetError):
                        pass  # a dead worker: _collect reports it
                else:
                    local[0] = _serve(self._local, command, data)
        except BaseException:
            self._collect(sent)  # no worker may be left owing a reply
            raise
        return self._collect(sent) | local

    def reset(self, seed: int | list[int] | None = None, env_idx: torch.Tensor | None = None):
        """Reset all envs, or only ``env_idx`` (the others keep their state); env i gets the
        episode seed ``seed + i``, or ``seed[i]`` for a list. ``obs`` is the whole batch;
        ``info`` covers the reset envs."""
        seeds = self._reset_seeds(seed)
        envs = range(self.num_envs) if env_idx is None else sorted({int(i) for i in torch.as_tensor(env_idx).reshape(-1)})
        if envs and not 0 <= envs[0] <= envs[-1] < self.num_envs:
            raise ValueError(f"env_idx must lie in 0..{self.num_envs - 1}, got {list(envs)}")
        by_share = {}
        for share in reversed(range(self.num_workers + 1)):  # workers first, share 0 last
            first = self._bounds[share]
            mine = [(i - first, None if seeds is None else seeds[i]) for i in envs if i in self._share_range(share)]
            if mine:
                by_share[share] = mine
        replies = self._exchange((share, "reset", data) for share, data in by_share.items())
        self._obs = self._obs.clone()  # the batch handed out by the last call stays as it was
        infos = []
        for share in sorted(by_share):
            obs, info = replies[share]
            self._obs[[self._bounds[share] + j for j, _ in by_share[share]]] = torch.from_numpy(obs)
            infos.append(info)
        return self._obs, self._cat_infos(infos)

    def step(self, actions):
        actions = validate_discrete_actions(actions, self.num_actions, self.num_envs, "cpu")
        return self._step_shares(lambda lo, hi: actions[lo:hi])[1]

    def act_and_step(self, policy, obs: torch.Tensor):
        """``policy(obs[rows], rows)`` for each share's ``rows`` (a range of env indices) in
        turn, each share sent off as soon as its actions exist: the workers step while the policy
        runs for the next share and while this process steps share 0. Returns (actions, step
        results)."""
        return self._step_shares(lambda lo, hi: policy(obs[lo:hi], range(lo, hi)))

    def _step_shares(self, actions_for):
        pieces = {}

        def requests():  # workers' shares first, share 0 (stepped right here) last
            for share in reversed(range(self.num_workers + 1)):
                lo, hi = self._bounds[share], self._bounds[share + 1]
                pieces[share] = validate_discrete_actions(actions_for(lo, hi), self.num_actions, hi - lo, "cpu")
                yield share, "step", pieces[share].numpy()

        replies = self._exchange(requests())
        obs, reward, terminated, truncated, infos = zip(*(replies[share] for share in sorted(replies)))
        self._obs = torch.from_numpy(np.concatenate(obs))
        actions = torch.cat([pieces[share] for share in sorted(pieces)])
        return actions, (self._obs, torch.from_numpy(np.concatenate(reward)), torch.from_numpy(np.concatenate(terminated)),
                         torch.from_numpy(np.concatenate(truncated)), self._cat_infos(list(infos)))

    @staticmethod
    def _cat_infos(infos: list[dict]) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.concatenate([i[k] for i in infos])) for k in infos[0]} if infos else {}

    def render(self):
        raise NotImplementedError("render() is only available in a single-process env (num_envs=1 on CPU)")

    def close(self):
        if getattr(self, "_closed", True):
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass  # already gone
        for env in self._local:
            env.close()
        for conn, proc in zip(self._conns, self._procs):
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
            conn.close()
