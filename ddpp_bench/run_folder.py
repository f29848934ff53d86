"""A run's folder: ``config.json``, ``metrics.csv`` (its schema), ``checkpoint.pt`` (its format,
read purely by :func:`read_checkpoint`, checked against the run's settings by
:meth:`RunFolder.load_state`; the resume policy is :meth:`RunFolder.resume`) and
TensorBoard event files. Written by training, read by evaluation, sweeps, tuning and the
leaderboard."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import numbers
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter

from ddpp_bench.agents import config_type
from ddpp_bench.agents.configs import completed_config
from ddpp_bench.cli import one_line
from ddpp_bench.config import CONFIG_FIELDS, DemoConfig, RunConfig
from ddpp_bench.io import (atomic_write_bytes, atomic_write_csv, atomic_write_json, check_file, code_state,
                           commit_label, package_versions, publishes, read_csv)
from ddpp_bench.machine import device_name, machine
from ddpp_bench.run_record import InvalidRun, differing_settings, read_metrics, read_run_record
from ddpp_bench.tasks import task_class

CHECKPOINT_FORMAT = 1


def exploration_field(task: str) -> str:
    key, best = task_class(task).exploration_metric
    return f"train_{best}_{key}"


def metric_fields(task: str) -> list[str]:
    """The columns of a run's metrics.csv, one row per iteration."""
    return (["iteration", "samples", "train_return_mean", "train_return_std", "greedy_return"]
            + [f"greedy_final_{m}" for m in task_class(task).episode_metrics]
            + ["gradient_steps", "subproblem_cap_hits", "subproblems_converged", "subproblem_end_loss", "masked_steps",
               "start_value", "planner_start_value", "start_policy_entropy", exploration_field(task),
               "wall_seconds"])


def finished_iterations(run_dir: Path) -> int:
    """Iterations a run folder has done: what its checkpoint says, where metrics.csv agrees, else
    metrics.csv's rows (a committed run keeps no checkpoint); SystemExit naming the files and
    both counts otherwise. metrics.csv may lag the checkpoint by one iteration (a kill between
    the two writes, see RunFolder.save); it is then rewritten from the checkpoint's rows, as the
    next iteration would, so that a run whose last iteration was cut so is skipped as finished
    with all its rows on disk."""
    run_dir = Path(run_dir)
    path, checkpoint = run_dir / "metrics.csv", run_dir / "checkpoint.pt"
    rows = len(read_metrics(path)) if path.exists() else 0
    if not checkpoint.exists():
        return rows
    state = read_checkpoint(checkpoint)
    done = state["iteration"]
    if rows not in (done, done - 1):
        raise SystemExit(f"{run_dir}: checkpoint.pt has done {done} iteration(s) and metrics.csv records {rows}; "
                         "one of them is not this run's: move the folder away to train it again")
    if rows < done:
        atomic_write_csv(path, state["metrics"], metric_fields(state["identity"]["task"]))
    return done


def read_checkpoint(path: Path) -> dict:
    """A checkpoint's contents, on the CPU: ``identity`` (RunConfig.identity() of its run),
    ``iteration`` (iterations done), ``metrics`` (their rows), ``wall_seconds``, ``record`` (the
    run's config.json when it was saved; absent from older checkpoints) and ``agent`` (the
    agent's state_dict, which ``load_state_dict`` moves onto the agent's device; the generator's
    state must stay a CPU tensor). Raises SystemExit naming the file if it is not a readable
    ddpp-bench checkpoint."""
    try:
        check_file(path)
        state = torch.load(path, map_location="cpu", weights_only=True)  # tensors and plain data: a checkpoint runs no code
        fault = checkpoint_fault(state)
    except Exception as err:
        fault = f"{type(err).__name__}: {one_line(err)}"
    if fault:
        raise SystemExit(f"checkpoint {path} is corrupt or not a ddpp-bench checkpoint ({fault}); "
                         "remove the run folder to start over") from None
    return state


def checkpoint_fault(state) -> str | None:
    """What makes ``state`` not a whole checkpoint of this format (None when it is one): its
    fields, iterations done as whole rows of finite metrics, and an agent state."""
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        return f"format {state.get('format') if isinstance(state, dict) else type(state).__name__!r}, not {CHECKPOINT_FORMAT}"
    kinds = dict(identity=dict, iteration=int, metrics=list, wall_seconds=(int, float), agent=dict)
    for key, kind in kinds.items():
        if isinstance(state.get(key), bool) or not isinstance(state.get(key), kind):
            return f"its {key} is {type(state.get(key)).__name__}"
    if state["iteration"] < 0 or len(state["metrics"]) != state["iteration"]:
        return f"{len(state['metrics'])} metric rows for {state['iteration']} iterations done"
    for row in state["metrics"]:
        if not isinstance(row, dict) or not all(v == "" or (isinstance(v, (int, float)) and math.isfinite(v))
                                                for v in row.values()):
            return f"a metrics row that is not finite numbers: {row!r:.80}"
    if missing := [k for k in ("config", "net", "optimizer", "memory", "counters", "generator") if k not in state["agent"]]:
        return f"an agent state without {', '.join(missing)}"
    return None


def load_agent(agent, state: dict, path: Path) -> None:
    """``agent`` set to a checkpoint's agent state; SystemExit naming the file if it does not fit."""
    try:
        agent.load_state_dict(state["agent"])
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as err:
        raise SystemExit(f"checkpoint {path} does not hold this run's agent ({type(err).__name__}: {one_line(err)}); "
                         "remove the run folder to start over") from None



def atomic_torch_save(path: Path, obj) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())

class RunFolder:
    """The files of one run, all written atomically, and its TensorBoard event files. ``dir``
    defaults to cfg.run_dir (a Ray worker's scratch copy, or a run folder moved since, lies
    elsewhere); config.json still records cfg as given."""

    def __init__(self, cfg: RunConfig, dir: Path | None = None):
        self.cfg = cfg
        self.dir = cfg.run_dir if dir is None else Path(dir)
        self.checkpoint = self.dir / "checkpoint.pt"
        self.metrics = self.dir / "metrics.csv"
        self._tensorboard: SummaryWriter | None = None
        self.record: dict | None = None  # config.json as written, kept in every checkpoint
        self._checkpointed_record: dict | None = None  # the resumed checkpoint's copy
        self.kept = 0  # iterations the checkpoint on disk holds (resume() and save() set it)

    def resume(self, agent) -> tuple[int, list[dict], float]:
        """(iterations done, metric rows, wall seconds) from the checkpoint, loaded into
        ``agent``, or a fresh start (0, [], 0.0). A checkpoint is continued only with
        cfg.resume and only into the settings that made it."""
        if not self.checkpoint.exists():
            if self.metrics.exists():  # e.g. a committed run whose checkpoint stayed elsewhere
                raise SystemExit(f"{self.dir} holds metrics but no checkpoint to resume from; "
                                 "move the folder away to train it again, or choose another --out-root/--seed")
            return 0, [], 0.0
        if not self.cfg.resume:
            raise SystemExit(f"{self.dir} already holds a checkpoint; pass --resume to continue it, "
                             "or choose another --out-root/--seed")
        state = self.load_state()
        load_agent(agent, state, self.checkpoint)
        self._checkpointed_record = state.get("record")
        self._repair_metrics(state)
        self.kept = state["iteration"]
        return state["iteration"], state["metrics"], state["wall_seconds"]

    def _repair_metrics(self, state: dict) -> None:
        """Rewrite metrics.csv from the checkpoint's rows when it is missing, malformed or not
        those rows (the checkpoint is the run's state; metrics.csv its copy), saying so."""
        rows = [{k: str(v) for k, v in row.items()} for row in state["metrics"]]
        try:
            on_disk = read_metrics(self.metrics)
            if on_disk == rows:
                return
            why = f"holds {len(on_disk)} row(s) that are not the checkpoint's {len(rows)}"
        except InvalidRun as err:
            why = err.why
        atomic_write_csv(self.metrics, state["metrics"], metric_fields(self.cfg.task))
        print(f"{self.metrics}: {why}; repaired from the checkpoint ({len(rows)} iterations)")

    def load_state(self) -> dict:
        """The checkpoint's contents (see read_checkpoint), refused if other settings than
        cfg's made it."""
        state = read_checkpoint(self.checkpoint)
        if diff := differing_settings(self._completed_identity(state["identity"]), self.cfg.identity()):
            raise SystemExit(f"checkpoint {self.checkpoint} was made with other settings ({', '.join(diff)} "
                             "differ); resume with the run's own settings, or start a new run folder")
        return state

    def _completed_identity(self, identity: dict) -> dict:
        """A checkpoint's identity with the settings added since it was written, as they were
        then: the agent's new fields at their defaults (off), the evaluation count of its
        config.json."""
        identity = dict(identity)
        identity["agent"] = completed_config(config_type(identity["algo"]), identity["agent"])
        if "eval_episodes" not in identity:
            identity["eval_episodes"] = read_run_record(self.dir).get("eval_episodes")
        return identity

    def remove_if_unused(self, root: Path) -> None:
        """Remove what the run wrote (its record, lock and event files, and the parents it
        created below ``root``) if it never finished an iteration: a run that fails or is
        interrupted before its first checkpoint leaves nothing, and loses nothing (the next start
        begins at iteration 0 all the same). Any other file keeps the folder."""
        if self.checkpoint.exists() or (self.dir / "metrics.csv").exists():
            return
        for path in [self.dir / "config.json", self.dir / "run.lock", *self.dir.glob("events.out.tfevents.*")]:
            path.unlink(missing_ok=True)
        folder = self.dir
        while folder != Path(root) and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
            folder = folder.parent

    def write_config(self, device: torch.device, start: int, lockstep: dict | None = None):
        """config.json: the run's settings and what made it. ``starts`` lists every start of the
        run (the iteration it began at, its code: commit, dirty flag and diff hash, the machine,
        and ``lockstep``: how many seeds trained together, this one's index among them, and
        whether they learned as one population); ``commit`` names the first start's code,
        ``versions``, ``hardware`` and ``machine`` the latest start's."""
        previous = self._previous_record() if start else {}
        starts = previous.get("starts")
        if starts is None:  # a record made before starts were kept names only its latest start's code
            starts = [{"iteration": None, "commit": previous["commit"]}] if "commit" in previous else []
        code, here = code_state(), machine(device)
        lockstep = dict(seeds=1, index=0, population=self.cfg.population) if lockstep is None else lockstep
        starts = starts + [{"iteration": start, **code, "torch_threads": self.cfg.torch_threads, "machine": here,
                            "lockstep": lockstep,
                            "time": datetime.now(timezone.utc).isoformat(timespec="seconds")}]
        record = dataclasses.asdict(self.cfg) | {
            "agent_config": dataclasses.asdict(self.cfg.agent_config()),
            "versions": package_versions(),
            "commit": previous.get("commit", commit_label(code)),
            "hardware": device_name(device), "torch_device": str(device), "machine": here, "starts": starts,
        }
        atomic_write_json(self.dir / "config.json", record)
        self.record = json.loads(json.dumps(record, default=str))  # as config.json holds it

    def keep_finished_record(self) -> None:
        """A finished run, resumed: its config.json as it is, restored from the checkpoint's copy
        if lost; refused (SystemExit) where it names another run than this folder's."""
        record = self._previous_record()
        if not (self.dir / "config.json").exists():
            atomic_write_json(self.dir / "config.json", record)
        differ = [f"{key} {record.get(key)!r}" for key in ("task", "algo", "seed") if record.get(key) != getattr(self.cfg, key)]
        if differ:
            raise SystemExit(f"{self.dir / 'config.json'} records {', '.join(differ)}, but the run in this folder "
                             f"(its checkpoint) is {self.cfg.task} {self.cfg.algo} seed {self.cfg.seed}: the record "
                             "is another run's; restore this run's, or move the folder away")

    def _previous_record(self) -> dict:
        """The resumed run's record: its config.json, else the copy in its checkpoint (a lost
        config.json is restored with every start it recorded); refused when neither is there."""
        if (self.dir / "config.json").exists():
            return read_run_record(self.dir)
        if self._checkpointed_record is None:
            raise SystemExit(f"{self.dir} has lost its config.json and its checkpoint holds no copy (a checkpoint "
                             "from before it kept one): restore config.json to resume, or move the folder away")
        print(f"{self.dir}: config.json was missing; restored from the checkpoint's copy of the run's record")
        return self._checkpointed_record

    def save(self, agent, iteration: int, rows: list[dict], wall: float):
        # Events, then checkpoint, then metrics: a crash in between leaves a checkpoint that
        # already holds the rows (--resume rewrites metrics.csv from it), or events past the
        # checkpoint, which the resumed run's purge_step drops.
        self.log_scalars(rows[-1])
        atomic_torch_save(self.checkpoint, dict(
            format=CHECKPOINT_FORMAT, identity=self.cfg.identity(), iteration=iteration,
            metrics=rows, wall_seconds=wall, agent=agent.state_dict(), record=self.record))
        self.kept = iteration
        atomic_write_csv(self.metrics, rows, metric_fields(self.cfg.task))

    def tensorboard(self, purge_step: int | None = None) -> SummaryWriter:
        """This process's event writer (one new event file per process). With purge_step,
        TensorBoard drops the events of earlier files at that step or later: what a run killed
        after its last checkpoint had logged, and now logs again."""
        if self._tensorboard is None:
            self._tensorboard = SummaryWriter(str(self.dir), purge_step=purge_step)
        return self._tensorboard

    def log_scalars(self, row: dict):
        """Every numeric field of a metrics row, at global step = samples; columns added to the
        rows later show up without changes here."""
        step = int(row["samples"])
        writer = self.tensorboard(purge_step=step)
        for name, value in row.items():
            if isinstance(value, numbers.Real):  # "" (no greedy episodes) is not logged
                writer.add_scalar(name, value, step)
        writer.flush()  # live in `tensorboard --logdir`, and on disk before the checkpoint

    def log_video(self, video: Path, step: int, max_side: int = 256):
        """A recorded mp4 as a TensorBoard video under greedy_video/<name>, subsampled to at most
        ``max_side`` pixels a side: TensorBoard stores videos as GIFs, and a FlipCloth episode
        (~550 frames of the 512x512 camera) would take ~16 MB at full size."""
        import imageio.v2 as imageio

        with imageio.get_reader(video) as reader:
            fps = reader.get_meta_data().get("fps", 10)
            frames = np.stack([frame for frame in reader.iter_data()])  # (T, H, W, C) uint8
        stride = math.ceil(max(frames.shape[1:3]) / max_side)
        frames = torch.from_numpy(frames[:, ::stride, ::stride]).permute(0, 3, 1, 2)
        writer = self.tensorboard()
        writer.add_video(f"greedy_video/{video.stem}", frames[None], step, fps=fps)
        writer.flush()

    def close(self):
        if self._tensorboard is not None:
            self._tensorboard.close()
            self._tensorboard = None
