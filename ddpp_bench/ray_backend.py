"""``sweep --backend ray``: each job (one run, or seeds_per_process seeds in lockstep) is a Ray
task asking for 1 CPU (and 1 GPU where the cluster has GPUs, see RayConfig), on the cluster at
``--ray-address`` or on a local one started here, so one command fills a multi-node cluster.

Where results go:

- default: a run trains in a scratch folder on its node, and after every iteration sends its
  folder's files to a ``RunFolderStore`` actor pinned to the driver's node, which writes them
  atomically into the driver's ``--out-root``. Nodes need no shared filesystem, the driver's
  folders are live (TensorBoard) and always hold the last checkpoint.
- ``--ray-shared-out-root``: ``--out-root`` is on storage that every node mounts at the same
  path; runs write their folders there directly.

Fault tolerance: a job whose worker process (or node) dies is rerun by Ray (``max_retries``); the
rerun starts from the run folder's last checkpoint (fetched from the store, or found on the
shared storage), and resumed runs reproduce the uninterrupted run's metrics (ddpp_bench.training).
Errors raised by the run itself (divergence, bad settings) are reported, not retried.

The driver must run on a node of the cluster (the head, typically): the store lives on its node.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from ddpp_bench.cli import one_line
from ddpp_bench.config import RayConfig, RunConfig
from ddpp_bench.io import atomic_write_bytes
from ddpp_bench.training import run_job

# Written last, in this order (RunFolder.save's): a reader that sees a run's metrics.csv (which
# the sweep counts finished iterations by) also sees its checkpoint and events.
LAST_FILES = ("checkpoint.pt", "metrics.csv")


def read_tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` by relative path, without atomic writes' temp files."""
    if not folder.is_dir():
        return {}
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not (p.name.startswith(".") and p.name.endswith(".tmp"))}


def write_tree(folder: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` (as read_tree returns them) under ``folder``, each atomically, LAST_FILES last."""
    for name in sorted(files, key=lambda name: LAST_FILES.index(name) + 1 if name in LAST_FILES else 0):
        atomic_write_bytes(folder / name, files[name])


# num_cpus=0: it only writes files, and must not take a run's CPU. Its calls are idempotent
# (whole files, written atomically), so Ray may restart it and repeat them.
@ray.remote(num_cpus=0, max_restarts=-1, max_task_retries=-1)
class RunFolderStore:
    """The driver's out_root, for runs on any node: their folders' files in and out."""

    def __init__(self, out_root: str):
        self.out_root = Path(out_root)

    def files(self, run_subdir: str) -> dict[str, bytes]:
        return read_tree(self.out_root / run_subdir)

    def write(self, run_subdir: str, files: dict[str, bytes]) -> None:
        write_tree(self.out_root / run_subdir, files)


def train_on_node(cfgs: list[RunConfig], store, shared_root: str | None) -> list[tuple[str, str]]:
    """The Ray task: run_job on shared storage, or in a scratch copy of the run folders that
    starts as the store's and goes back to it after every iteration and at the end."""
    if shared_root is not None:
        return run_job(cfgs, root=Path(shared_root))
    scratch = Path(tempfile.mkdtemp(prefix="ddpp-bench-run-"))
    try:
        for cfg in cfgs:
            write_tree(scratch / cfg.run_subdir, ray.get(store.files.remote(str(cfg.run_subdir))))

        def send_back():  # waits, so that a rerun after a crash finds what was sent
            ray.get([store.write.remote(str(cfg.run_subdir), read_tree(scratch / cfg.run_subdir)) for cfg in cfgs])

        statuses = run_job(cfgs, root=scratch, on_saved=send_back)
        send_back()  # what came after the last iteration: the greedy video
        return statuses
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def run_on_ray(groups: list[list[RunConfig]], cfg: RayConfig, workers: int,
               out_root: Path) -> Iterator[list[tuple[str, str]]]:
    """Submit every job as a Ray task; yield each job's statuses as it ends. Uses this process's
    Ray connection if it has one, else connects to --ray-address or starts a local cluster of
    ``workers`` CPUs; results go to ``out_root`` (see the module docstring)."""
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=cfg.ray_address, num_cpus=workers if cfg.ray_address is None else None)
        except ConnectionError as err:
            raise SystemExit(f"--ray-address {cfg.ray_address}: no Ray cluster answers there ({one_line(err)})") from None
    try:
        resources = ray.cluster_resources()
        gpus = cfg.ray_gpus_per_run
        if gpus is None:
            gpus = 1.0 if resources.get("GPU", 0) > 0 else 0.0
        out_root = Path(out_root).resolve()  # the workers' working folders differ from the driver's
        if cfg.ray_shared_out_root:
            store, shared_root = None, str(out_root)
            where = f"written straight into the shared {out_root}"
        else:
            store = RunFolderStore.options(scheduling_strategy=NodeAffinitySchedulingStrategy(
                ray.get_runtime_context().get_node_id(), soft=False)).remote(str(out_root))
            shared_root = None
            where = f"sent back to this node's {out_root} after every iteration"
        print(f"ray backend: cluster of {resources.get('CPU', 0):g} CPUs, {resources.get('GPU', 0):g} GPUs; "
              f"each job asks for 1 CPU, {gpus:g} GPUs; results {where}", flush=True)
        options = dict(num_cpus=1, num_gpus=gpus, max_retries=cfg.ray_max_retries, retry_exceptions=False)
        task = ray.remote(train_on_node)
        pending = {}
        for group in groups:
            if not gpus and resources.get("GPU", 0):  # Ray leaves CUDA visible to tasks that ask for no GPU
                group = [dataclasses.replace(c, sim_backend="cpu", device="cpu") for c in group]
            name = f"{group[0].task}/{group[0].algo}/seed_{','.join(str(c.seed) for c in group)}"
            pending[task.options(name=name, **options).remote(group, store, shared_root)] = group
        while pending:
            [done], _ = ray.wait(list(pending), num_returns=1)
            group = pending.pop(done)
            try:
                yield ray.get(done)
            except ray.exceptions.RayError as err:  # e.g. the worker died more than max_retries times
                reason = f"{type(err).__name__}: {str(err).strip().splitlines()[0]}"
                yield [(str(c.run_dir), f"FAILED: {reason}") for c in group]
    finally:
        if started:
            ray.shutdown()
