"""Random-shift image augmentation for the policy's updates (RAD, Laskin et al. 2020; DrQ, Kostrikov et
al. 2021): each image is padded by `pad` pixels, repeating its edge, and cropped back to its size at a
random offset, so a camera policy cannot key on where exactly a feature sits in the frame."""

from __future__ import annotations

import numpy as np


def shift_images(cameras: np.ndarray, pad: int, rng: np.random.Generator) -> np.ndarray:
    """cameras (B, views, H, W, C) -> the same shape, each of the B x views images shifted by its own
    (dy, dx) in [-pad, pad]; pad 0 returns the input."""
    if pad == 0:
        return cameras
    b, views, h, w, _ = cameras.shape
    padded = np.pad(cameras, ((0, 0), (0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    dy, dx = (rng.integers(0, 2 * pad + 1, size=(b, views)) for _ in range(2))
    rows = (dy[..., None] + np.arange(h))[:, :, :, None]  # (B, views, H, 1)
    cols = (dx[..., None] + np.arange(w))[:, :, None, :]  # (B, views, 1, W)
    return padded[np.arange(b)[:, None, None, None], np.arange(views)[None, :, None, None], rows, cols]
