"""Cloth colours and the one red test shared by the renderer, the tests and the task reward.

The handkerchief is green on top (the side facing +z when it is laid flat by ``Cloth.reset``)
and red underneath.  ``is_red`` is the single definition of "a red pixel" in this project:
R > 120, R > 2 G and R > 2 B (on 0..255 RGB).  In the test scene (``render.make_preview_scene``
lights, top-down 84x84) the flat green cloth and the grey table give 0 red pixels and the
red underside of a fold passes it.
"""

from __future__ import annotations

import numpy as np
import torch

# sRGB 0..1 base colours used as SAPIEN material base_color (alpha 1).
GREEN_RGBA = (0.10, 0.62, 0.18, 1.0)
RED_RGBA = (0.80, 0.08, 0.08, 1.0)
# 0..255 versions, for readers of images and for documentation.
GREEN_RGB = tuple(int(round(c * 255)) for c in GREEN_RGBA[:3])
RED_RGB = tuple(int(round(c * 255)) for c in RED_RGBA[:3])

RED_MIN_R = 120  # R channel must exceed this (0..255)
RED_RATIO = 2.0  # and be more than this many times both G and B


def is_red(rgb):
    """Boolean mask of red pixels.

    ``rgb``: ``(..., 3)`` array or tensor, uint8 0..255 or float 0..1 (floats are scaled by 255
    when their maximum is <= 1).  Returns a bool array/tensor of shape ``rgb.shape[:-1]``.
    Rule: R > 120 and R > 2 G and R > 2 B.
    """
    if isinstance(rgb, torch.Tensor):
        x = rgb.float()
        if rgb.dtype.is_floating_point and x.numel() and x.max() <= 1.0:
            x = x * 255.0
        r, g, b = x[..., 0], x[..., 1], x[..., 2]
        return (r > RED_MIN_R) & (r > RED_RATIO * g) & (r > RED_RATIO * b)
    x = np.asarray(rgb)
    xf = x.astype(np.float32)
    if np.issubdtype(x.dtype, np.floating) and xf.size and xf.max() <= 1.0:
        xf = xf * 255.0
    r, g, b = xf[..., 0], xf[..., 1], xf[..., 2]
    return (r > RED_MIN_R) & (r > RED_RATIO * g) & (r > RED_RATIO * b)


def red_fraction(rgb):
    """Fraction of pixels of an ``(H, W, 3)`` (or ``(B, H, W, 3)``) image that are red.

    Returns a float for one image, or a ``(B,)`` array/tensor for a batch.
    """
    m = is_red(rgb)
    if isinstance(m, torch.Tensor):
        f = m.float().mean(dim=(-2, -1))
        return f.item() if f.ndim == 0 else f
    f = m.astype(np.float32).mean(axis=(-2, -1))
    return float(f) if np.ndim(f) == 0 else f
