"""The README's picture of each task: its render (the scene camera beside the agent's 84x84
observation, as its videos show it), after a few random actions. Writes docs/img/<task>.png.

    .venv/bin/python scripts/task_pictures.py [--tasks PlanarReach6-v1 ...] [--steps 3]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from PIL import Image

import ddpp_bench.tasks  # noqa: F401  (registers the tasks)

OUT = Path(__file__).resolve().parents[1] / "docs" / "img"
HEIGHT = 256


def _image(array: torch.Tensor) -> Image.Image:
    image = Image.fromarray(array.cpu().numpy().astype(np.uint8))
    return image.resize((round(HEIGHT * image.width / image.height), HEIGHT), Image.LANCZOS)


def picture(task: str, steps: int, seed: int) -> Path:
    env = gym.make(task, obs_mode="rgb", render_mode="rgb_array", num_envs=1)
    try:
        env.reset(seed=seed)
        generator = torch.Generator().manual_seed(seed)
        for _ in range(steps):
            env.step(torch.randint(env.action_space.n, (1,), generator=generator))
        frame = _image(env.render()[0])
    finally:
        env.close()
    path = OUT / f"{task}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    frame.save(path)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["PlanarReach6-v1", "PlanarReach15-v1", "FlipCloth-v0"])
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for task in args.tasks:
        print(f"wrote {picture(task, args.steps, args.seed)}")


if __name__ == "__main__":
    main()
