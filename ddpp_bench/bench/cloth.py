"""Time one pick-and-place action of the cloth (physics, and optionally one 84x84 render).

    python -m ddpp_bench.bench cloth                  # B=1 and B=16, eager
    python -m ddpp_bench.bench cloth --compile        # also the compiled substep (slow first call)
    python -m ddpp_bench.bench cloth --envs 1 --reps 9 --render
    python -m ddpp_bench.bench cloth --envs 1 --compile --baseline f311882   # speed-up over that commit's cloth

Actions are random picks inside the cloth's bounding box and random places over the table
region [-0.25, 0.25]^2 (fixed seed), so the timing includes the usual mix of distances.
Reports the median and min over ``reps`` actions (after one warm-up action).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import types
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from ddpp_bench.choices import TorchDevice
from ddpp_bench.cloth import pbd
from ddpp_bench.io import atomic_write_csv, check_replaceable, git_commit
from ddpp_bench.machine import device_name
from ddpp_bench.rollout import resolve_device
from ddpp_bench.cli import check_counts


@dataclass
class ClothBenchConfig:
    envs: list[int] = field(default_factory=lambda: [1, 16])
    """Batch sizes (cloths per batch) to time."""
    reps: int = 7
    """Timed actions per batch size."""
    compile: bool = False
    """Also time the compiled substep (TorchInductor, ``ClothConfig.compile``)."""
    render: bool = False
    """Add one 84x84 render (env 0) to every action."""
    device: TorchDevice = "cpu"
    """"auto" (cuda if available, else cpu), "cpu" or "cuda"."""
    threads: int = 1
    """torch threads."""
    out: Path | None = None
    """CSV to write the rows to (one per batch size and variant, the device named in each)."""
    baseline: str | None = None
    """A git revision whose cloth (its ``ddpp_bench/cloth/pbd.py``) acts alternately with this one,
    same seeds, in this process; rows add its median and the speed-up."""

    def __post_init__(self) -> None:
        check_counts(self, "envs", "reps", "threads")


def cloth_module_at(rev: str):
    """``ddpp_bench/cloth/pbd.py`` as it is at the git revision ``rev``, loaded as a module of its own."""
    root = Path(__file__).resolve().parents[2]
    shown = subprocess.run(["git", "-C", str(root), "show", f"{rev}:ddpp_bench/cloth/pbd.py"], capture_output=True, text=True)
    if shown.returncode != 0:
        raise SystemExit(f"--baseline {rev}: git show gives no ddpp_bench/cloth/pbd.py there ({shown.stderr.strip()})")
    name = f"ddpp_bench_cloth_pbd_at_{rev}"
    module = types.ModuleType(name)
    sys.modules[name] = module  # its dataclasses look their module up
    exec(compile(shown.stdout, f"{rev}:ddpp_bench/cloth/pbd.py", "exec"), module.__dict__)
    return module


class _TimedCloth:
    """One cloth (of ``module``, this package's by default) acting at random, optionally drawn."""

    def __init__(self, num_envs: int, compile: bool, render: bool, device: torch.device, seed: int,
                 module=None, **cfg_kw):
        module = module or pbd
        self.device, self.num_envs, self.render = device, num_envs, render
        self.g = torch.Generator().manual_seed(seed)
        self.cloth = module.Cloth(module.ClothConfig(compile=compile, **cfg_kw), num_envs=num_envs, device=device)
        if render:
            from ddpp_bench.cloth.render import ClothMeshRenderer, make_preview_scene, top_down_camera

            self.scene = make_preview_scene()
            self.cam = top_down_camera(self.scene, size=84)
            self.renderer = ClothMeshRenderer(self.cloth).build(self.scene, env_index=[0])

    def action(self):
        bb = self.cloth.bounding_box_xy().cpu()
        u = torch.rand(self.num_envs, 2, generator=self.g)
        pick = bb[:, :2] + u * (bb[:, 2:] - bb[:, :2])
        place = (torch.rand(self.num_envs, 2, generator=self.g) - 0.5) * 0.5
        self.cloth.pick_and_place(pick.to(self.device), place.to(self.device))
        if self.render:
            from ddpp_bench.cloth.render import take_rgb

            self.renderer.update()
            self.scene.update_render()
            take_rgb(self.cam)
        if self.device.type == "cuda":
            torch.cuda.synchronize()


def time_actions(num_envs: int, reps: int, compile: bool = False, render: bool = False,
                 device: torch.device | str = "cpu", seed: int = 0, baseline=None, **cfg_kw) -> dict:
    """Median, min and max ms of ``reps`` actions after a warm-up one. With ``baseline`` (a cloth
    module, :func:`cloth_module_at`) a cloth of it acts with the same seeds, alternating action
    for action, and the row adds its median and the speed-up: a ratio this machine's drifting
    speed leaves alone."""
    device = torch.device(device)
    t0 = time.perf_counter()
    timed = _TimedCloth(num_envs, compile, render, device, seed, **cfg_kw)
    timed.action()  # warm-up (includes the compile)
    first = time.perf_counter() - t0
    clothes = {"this": timed}
    if baseline is not None:
        clothes["baseline"] = _TimedCloth(num_envs, compile, render, device, seed, module=baseline, **cfg_kw)
        clothes["baseline"].action()
    ts = {name: [] for name in clothes}
    for _ in range(reps):
        for name, c in clothes.items():
            t = time.perf_counter()
            c.action()
            ts[name].append((time.perf_counter() - t) * 1e3)
    for v in ts.values():
        v.sort()
    # the dispatcher sees every eager op, and of a compiled call only its extern kernels (the
    # collision search's batched matmul): the fused kernels are counted as calls
    graph_calls = 0

    def counted(fn):
        def call(*args):
            nonlocal graph_calls
            graph_calls += 1
            return fn(*args)
        return call

    cloth = timed.cloth
    cloth._compiled = {name: counted(fn) for name, fn in cloth._compiled.items()}
    with _OpCounter() as counter:
        timed.action()
    mine = ts["this"]
    row = {"envs": num_envs, "compile": compile, "render": render, "median_ms": mine[len(mine) // 2],
           "min_ms": mine[0], "max_ms": mine[-1], "first_call_s": first, "aten_ops_per_action": counter.count,
           "compiled_calls_per_action": graph_calls}
    if baseline is not None:
        base = ts["baseline"][len(mine) // 2]
        row |= {"baseline_median_ms": base, "speedup": round(base / row["median_ms"], 3)}
    return row


class _OpCounter(TorchDispatchMode):
    """Counts the aten ops dispatched while active: an eager action's kernel launches on a GPU."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += 1
        return func(*args, **(kwargs or {}))


FIELDS = ["envs", "compile", "render", "device", "threads", "median_ms", "min_ms", "max_ms",
          "actions_per_s", "first_call_s", "aten_ops_per_action", "compiled_calls_per_action", "baseline",
          "baseline_median_ms", "speedup", "commit"]


def main(cfg: ClothBenchConfig) -> list[dict]:
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    print(f"torch {torch.__version__}, {cfg.threads} thread(s), load {os.getloadavg()[0]:.2f}")
    compiles = [False, True] if cfg.compile else [False]
    baseline = None if cfg.baseline is None else cloth_module_at(cfg.baseline)
    if cfg.out is not None:
        check_replaceable(cfg.out, [dict(envs=b, compile=c, render=cfg.render) for c in compiles for b in cfg.envs],
                          ("envs", "compile", "render"))
    rows = []
    for comp in compiles:
        for b in cfg.envs:
            r = time_actions(b, cfg.reps, compile=comp, render=cfg.render, device=device, baseline=baseline)
            print(f"B={b:4d} {'compiled' if comp else 'eager   '} render={cfg.render!s:5s} "
                  f"median {r['median_ms']:7.1f} ms  min {r['min_ms']:7.1f}  max {r['max_ms']:7.1f}"
                  f"  (first call incl. setup {r['first_call_s']:.1f} s)", flush=True)
            if baseline is not None:
                print(f"       baseline {cfg.baseline}: median {r['baseline_median_ms']:7.1f} ms, speed-up {r['speedup']:.2f}x", flush=True)
            rows.append(r | dict(device=device_name(device), threads=cfg.threads, baseline=cfg.baseline or "",
                                 actions_per_s=round(1000 * b / r["median_ms"], 1), commit=git_commit()))
            if cfg.out is not None:  # rewritten after every row: a stage cut short keeps what it measured
                atomic_write_csv(cfg.out, rows, FIELDS)
    return rows
