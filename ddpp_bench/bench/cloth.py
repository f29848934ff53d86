"""Time one pick-and-place action of the cloth (physics, and optionally one 84x84 render).

    python -m ddpp_bench.bench cloth                  # B=1 and B=16, eager
    python -m ddpp_bench.bench cloth --compile        # also the compiled substep (slow first call)
    python -m ddpp_bench.bench cloth --envs 1 --reps 9 --render

Actions are random picks inside the cloth's bounding box and random places over the table
region [-0.25, 0.25]^2 (fixed seed), so the timing includes the usual mix of distances.
Reports the median and min over ``reps`` actions (after one warm-up action).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from ddpp_bench.choices import TorchDevice
from ddpp_bench.cloth import Cloth, ClothConfig
from ddpp_bench.io import atomic_write_csv, check_replaceable, git_commit
from ddpp_bench.machine import device_name
from ddpp_bench.rollout import resolve_device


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


def time_actions(num_envs: int, reps: int, compile: bool = False, render: bool = False,
                 device: torch.device | str = "cpu", seed: int = 0, **cfg_kw) -> dict:
    device = torch.device(device)
    g = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    cloth = Cloth(ClothConfig(compile=compile, **cfg_kw), num_envs=num_envs, device=device)
    renderer = scene = cam = None
    if render:
        from ddpp_bench.cloth.render import ClothMeshRenderer, make_preview_scene, take_rgb, top_down_camera

        scene = make_preview_scene()
        cam = top_down_camera(scene, size=84)
        renderer = ClothMeshRenderer(cloth).build(scene, env_index=[0])

    def action():
        bb = cloth.bounding_box_xy().cpu()
        u = torch.rand(num_envs, 2, generator=g)
        pick = bb[:, :2] + u * (bb[:, 2:] - bb[:, :2])
        place = (torch.rand(num_envs, 2, generator=g) - 0.5) * 0.5
        cloth.pick_and_place(pick.to(device), place.to(device))
        if render:
            renderer.update()
            scene.update_render()
            take_rgb(cam)
        if device.type == "cuda":
            torch.cuda.synchronize()

    action()  # warm-up (includes the compile)
    first = time.perf_counter() - t0
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        action()
        ts.append((time.perf_counter() - t) * 1e3)
    ts.sort()
    # the dispatcher sees every eager op, and of a compiled call only its extern kernels (the
    # collision search's batched matmul): the fused kernels are counted as calls
    graph_calls = 0

    def counted(fn):
        def call(*args):
            nonlocal graph_calls
            graph_calls += 1
            return fn(*args)
        return call

    cloth._compiled = {name: counted(fn) for name, fn in cloth._compiled.items()}
    with _OpCounter() as counter:
        action()
    return {"envs": num_envs, "compile": compile, "render": render, "median_ms": ts[len(ts) // 2],
            "min_ms": ts[0], "max_ms": ts[-1], "first_call_s": first, "aten_ops_per_action": counter.count,
            "compiled_calls_per_action": graph_calls}


class _OpCounter(TorchDispatchMode):
    """Counts the aten ops dispatched while active: an eager action's kernel launches on a GPU."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += 1
        return func(*args, **(kwargs or {}))


FIELDS = ["envs", "compile", "render", "device", "threads", "median_ms", "min_ms", "max_ms",
          "actions_per_s", "first_call_s", "aten_ops_per_action", "compiled_calls_per_action", "commit"]


def main(cfg: ClothBenchConfig) -> list[dict]:
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    print(f"torch {torch.__version__}, {cfg.threads} thread(s), load {os.getloadavg()[0]:.2f}")
    compiles = [False, True] if cfg.compile else [False]
    if cfg.out is not None:
        check_replaceable(cfg.out, [dict(envs=b, compile=c, render=cfg.render) for c in compiles for b in cfg.envs],
                          ("envs", "compile", "render"))
    rows = []
    for comp in compiles:
        for b in cfg.envs:
            r = time_actions(b, cfg.reps, compile=comp, render=cfg.render, device=device)
            print(f"B={b:4d} {'compiled' if comp else 'eager   '} render={cfg.render!s:5s} "
                  f"median {r['median_ms']:7.1f} ms  min {r['min_ms']:7.1f}  max {r['max_ms']:7.1f}"
                  f"  (first call incl. setup {r['first_call_s']:.1f} s)", flush=True)
            rows.append(r | dict(device=device_name(device), threads=cfg.threads,
                                 actions_per_s=round(1000 * b / r["median_ms"], 1), commit=git_commit()))
            if cfg.out is not None:  # rewritten after every row: a stage cut short keeps what it measured
                atomic_write_csv(cfg.out, rows, FIELDS)
    return rows
