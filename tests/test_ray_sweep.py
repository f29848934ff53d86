"""sweep --backend ray on a local 2-CPU Ray cluster: the run folders equal the local backend's, a
worker killed mid-run is retried and resumes to the same metrics, shared-storage mode, bad input."""

import dataclasses
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
import ray
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

import ddpp_bench
from ddpp_bench.agents import DDPPConfig, DQNConfig
from ddpp_bench.config import RayConfig
from ddpp_bench.io import read_csv
from ddpp_bench.training import train
from ddpp_bench.sweep import SweepConfig, sweep

# Tiny runs: 1 episode of 3 steps per iteration, small memories (small checkpoints to send back).
TINY = dict(tasks=["PlanarReach6-v1"], episodes_per_iteration=1, steps_per_episode=3,
            dqn=DQNConfig(learning_starts=2, batch_size=2, memory_capacity=20),
            ddpp=DDPPConfig(batch_size=2, num_subproblems=1, min_steps=1, max_steps=2, memory_capacity=20))
# Runs whose iterations (2 episodes of 10 steps) take long enough to kill one partway.
SMALL = TINY | dict(episodes_per_iteration=2, steps_per_episode=10,
                    dqn=DQNConfig(learning_starts=8, batch_size=8, memory_capacity=100))


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]


def event_files(run_dir: Path) -> list[Path]:
    return sorted(run_dir.glob("events.out.tfevents.*"))


def scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def run_dirs(root: Path) -> list[Path]:
    return sorted(p.parent.relative_to(root) for p in root.rglob("metrics.csv"))


@pytest.mark.slow
def test_ray_sweep_matches_local_backend(tmp_path, capsys):
    """2 algorithms x 2 seeds x 2 iterations, on a local Ray cluster the sweep starts itself
    (files sent back to the driver) and with the local backend: the same run folders."""
    grid = dict(TINY, algos=["dqn", "ddpp"], seeds="0-1", iterations=2, workers=1)
    sweep(SweepConfig(out_root=tmp_path / "local", **grid))
    status = sweep(SweepConfig(out_root=tmp_path / "ray", backend="ray", **grid | dict(workers=2)))
    assert len(status) == 4 and all(s.startswith("done") for s in status.values()), status
    assert "results sent back to this node's" in capsys.readouterr().out
    assert not ray.is_initialized()  # the cluster it started is shut down
    runs = run_dirs(tmp_path / "local")
    assert len(runs) == 4 and run_dirs(tmp_path / "ray") == runs
    for run in runs:
        local, remote = tmp_path / "local" / run, tmp_path / "ray" / run
        names = {p.relative_to(local).as_posix() for p in local.rglob("*") if not p.name.startswith("events.")}
        assert {p.relative_to(remote).as_posix() for p in remote.rglob("*") if not p.name.startswith("events.")} == names
        assert len(event_files(remote)) == 1
        assert without_wall(read_csv(remote / "metrics.csv")) == without_wall(read_csv(local / "metrics.csv"))
        # the same settings; each records its own start (time, threads: all cores for the one local
        # worker, the one CPU a Ray task gets)
        config_local, config_remote = ({k: v for k, v in json.loads((d / "config.json").read_text()).items()
                                        if k not in ("out_root", "starts", "torch_threads")} for d in (local, remote))
        assert config_remote == config_local
        assert json.loads((remote / "config.json").read_text())["torch_threads"] == 1
        tb_local, tb_remote = scalars(local), scalars(remote)
        del tb_local["wall_seconds"], tb_remote["wall_seconds"]
        assert tb_remote == tb_local
    # Everything finished: a rerun has nothing to do (and starts no cluster).
    assert sweep(SweepConfig(out_root=tmp_path / "ray", backend="ray", **grid)) == {}


@pytest.fixture(scope="module")
def ray_cluster():
    """A local 2-CPU cluster whose processes are this test process's descendants; sweeps use
    this connection."""
    ray.init(num_cpus=2, include_dashboard=False)
    yield
    ray.shutdown()


@pytest.mark.slow
def test_killed_worker_is_retried_and_resumes_from_checkpoint(tmp_path, ray_cluster):
    """SIGKILL the Ray worker of a run after its first checkpoint reached the driver: Ray reruns
    the task, which resumes from that checkpoint; metrics and TensorBoard steps equal an
    uninterrupted run's."""
    cfg = SweepConfig(out_root=tmp_path / "ray", backend="ray", algos=["dqn"], seeds="0", iterations=6, **SMALL)
    [job] = cfg.jobs()
    train(dataclasses.replace(job, out_root=tmp_path / "clean"), progress=False)
    clean = read_csv(tmp_path / "clean" / job.run_subdir / "metrics.csv")

    results = {}
    driver = threading.Thread(target=lambda: results.update(sweep(cfg)))
    driver.start()
    metrics = job.run_dir / "metrics.csv"
    # Hang guards only, generous: Ray runs its workers niced, so on a loaded machine the
    # killed run's retry takes minutes (the assertions are on the results, never on time).
    deadline = time.time() + 900
    while not (metrics.exists() and read_csv(metrics)) and driver.is_alive() and time.time() < deadline:
        time.sleep(0.02)
    workers = [p for p in psutil.Process().children(recursive=True)
               if p.cmdline()[:1] == ["ray::PlanarReach6-v1/dqn/seed_0"]]
    assert len(workers) == 1, "no running Ray task to kill"
    killed_after = len(read_csv(metrics))
    os.kill(workers[0].pid, signal.SIGKILL)
    driver.join(timeout=1800)
    assert not driver.is_alive(), "the sweep did not finish within 30 min"
    assert killed_after < 6, "the run finished before it could be killed"
    assert list(results.values())[0].startswith("done"), results

    rows = read_csv(metrics)
    assert len(rows) == 6 and without_wall(rows) == without_wall(clean)
    files = event_files(job.run_dir)
    assert len(files) == 2, "one event file per attempt"
    rerun_steps = {e.step for e in EventFileLoader(str(files[-1])).Load() if e.HasField("summary")}
    assert min(rerun_steps) > 20, "the rerun started over instead of resuming"
    # Over both files, every iteration exactly once (the rerun's purge_step drops any overlap).
    iterations = scalars(job.run_dir)["iteration"]
    assert [(step, int(value)) for step, value in iterations] == [(20 * i, i) for i in range(1, 7)]


def test_shared_out_root_writes_directly(tmp_path, ray_cluster, capsys):
    cfg = SweepConfig(out_root=tmp_path, backend="ray", algos=["mdqn"], seeds="3", iterations=1,
                      ray=RayConfig(ray_shared_out_root=True), **TINY)
    status = sweep(cfg)
    assert list(status.values())[0].startswith("done"), status
    assert "written straight into the shared" in capsys.readouterr().out
    run = tmp_path / "PlanarReach6-v1" / "mdqn" / "seed_3"
    assert len(read_csv(run / "metrics.csv")) == 1 and (run / "checkpoint.pt").exists() and event_files(run)
    assert ray.is_initialized()  # the sweep used this process's connection and left it open


def test_bad_backend_settings(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="--ray-\\* options apply to --backend ray only"):
        SweepConfig(ray=RayConfig(ray_address="auto")).jobs()
    with pytest.raises(ValueError, match="ray_max_retries must be >= 0"):
        SweepConfig(backend="ray", ray=RayConfig(ray_max_retries=-1)).jobs()
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    monkeypatch.delitem(sys.modules, "ddpp_bench.ray_backend", raising=False)
    monkeypatch.delattr(ddpp_bench, "ray_backend", raising=False)
    with pytest.raises(SystemExit, match=r"--backend ray needs Ray.*pip install 'ddpp-bench\[ray\]'"):
        sweep(SweepConfig(out_root=tmp_path, backend="ray", algos=["dqn"], seeds="0", iterations=1, **TINY))
