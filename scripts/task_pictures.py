"""The docs' clip of each task, docs/img/<task>.gif: its video (the scene camera beside the
agent's 84x84 observation, each step's reward and info written on it, as ``evaluate --video``
records it) of a few of the planner's actions: the reaching planner's plan from the reference
table, the cloth's one-action lookahead.

    .venv/bin/python scripts/task_pictures.py [--tasks PlanarReach6-v1 ...] [--clip-actions 4]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import torch
from PIL import Image

from ddpp_bench.envs import make_env
from ddpp_bench.evidence.reference import cloth_planner_episode
from ddpp_bench.reference_table import planner_plan

OUT = Path(__file__).resolve().parents[1] / "docs" / "img"
CLIP_HEIGHT = 200
CLIP_FRAME_MS = 100  # the videos' 10 fps
CLIP_MAX_FRAMES = 90


def _image(array: np.ndarray, height: int) -> Image.Image:
    image = Image.fromarray(np.asarray(array, dtype=np.uint8))
    return image.resize((round(height * image.width / image.height), height), Image.LANCZOS).quantize(colors=128)


def planner_actions(task: str, actions: int, seed: int) -> list[int]:
    plan = planner_plan(task)
    if plan is not None:
        return plan[:actions]
    env = make_env(task, seed=seed, sim_backend="cpu")  # the cloth: plans per episode
    try:
        candidates = list(range(env.unwrapped.num_actions))
        return cloth_planner_episode(env, seed, candidates, steps=actions)[1]
    finally:
        env.close()


def clip(task: str, actions: int, seed: int) -> Path:
    """The recorded video (ManiSkill's RecordEpisode, as ``evaluate --video`` makes it) of the
    planner's first ``actions`` actions, as a GIF."""
    plan = planner_actions(task, actions, seed)
    with tempfile.TemporaryDirectory() as scratch:
        env = make_env(task, seed=seed, sim_backend="cpu", video_dir=scratch)
        try:
            env.reset(seed=seed)
            for action in plan:
                env.step(torch.tensor([action]))
        finally:
            env.close()  # writes the video
        (video,) = Path(scratch).glob("*.mp4")
        with imageio.get_reader(video) as reader:  # its length is unknown (inf) before the end
            frames = list(reader.iter_data())
    frames = frames[::max(1, -(-len(frames) // CLIP_MAX_FRAMES))]
    images = [_image(frame, CLIP_HEIGHT) for frame in frames]
    path = OUT / f"{task}.gif"
    images[0].save(path, save_all=True, append_images=images[1:], duration=CLIP_FRAME_MS, loop=0, optimize=True)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["PlanarReach6-v1", "PlanarReach15-v1", "FlipCloth-v0"])
    parser.add_argument("--clip-actions", type=int, default=None,
                        help="the planner's actions in the clip (default: a whole reaching episode, 4 on the cloth)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    OUT.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        actions = args.clip_actions or (4 if task.startswith("FlipCloth") else 30)
        print(f"wrote {clip(task, actions, args.seed)}", flush=True)


if __name__ == "__main__":
    main()
