"""How observations are stored as tensors, the one rule the envs (their shared buffers) and the
agents (their memories) follow: uint8 images (C, H, W), float32 state vectors (d,)."""

from __future__ import annotations

import torch


def observation_dtype(obs_shape: tuple[int, ...]) -> torch.dtype:
    """uint8 for images (C, H, W), float32 for state vectors (d,)."""
    return torch.uint8 if len(obs_shape) == 3 else torch.float32
