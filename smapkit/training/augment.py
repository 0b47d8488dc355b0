"""Photometric augmentation of training views: what makes real frames harder to match.

Applied to the uint8 RGB views of one tuple, (V, H, W, 3). Shared across the tuple: a camera
response (gamma) and contrast; per view: exposure and white-balance drift (auto-exposure
between frames), Poisson-Gaussian sensor noise on linear intensities (shot + read noise,
then the response curve and 8-bit quantisation), and with some probability vignetting, a
slight blur and JPEG recompression (8x8 block artefacts). Every draw comes from ``rng``.
"""
from __future__ import annotations

import cv2
import numpy as np


def augment_views(views_vhw3: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Augmented copy of ``views_vhw3`` (uint8). ``strength`` scales every amplitude (0 = off)."""
    if strength <= 0:
        return views_vhw3.copy()
    v, h, w, _ = views_vhw3.shape
    linear = (views_vhw3.astype(np.float32) / 255.0) ** 2.2
    gamma = np.exp(rng.normal(0.0, 0.12 * strength))
    contrast = np.exp(rng.normal(0.0, 0.1 * strength))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    vignette = 1.0 - rng.uniform(0.0, 0.35 * strength) * r2 if rng.random() < 0.5 else np.ones_like(r2)
    shot = rng.uniform(0.0, 0.012 * strength)      # variance per unit of linear signal
    read = rng.uniform(0.0, 0.006 * strength)      # std of the read noise
    jpeg = rng.random() < 0.5
    blur = rng.random() < 0.25
    out = np.empty_like(views_vhw3)
    for i in range(v):
        exposure = np.exp(rng.normal(0.0, 0.12 * strength))
        balance = np.exp(rng.normal(0.0, 0.04 * strength, 3)).astype(np.float32)
        x = linear[i] * exposure * balance * vignette[..., None]
        x = x + rng.normal(0.0, 1.0, x.shape).astype(np.float32) * np.sqrt(shot * np.clip(x, 0, None) + read ** 2)
        x = np.clip(x, 0.0, 1.0) ** (1.0 / (2.2 * gamma))
        x = np.clip((x - 0.5) * contrast + 0.5, 0.0, 1.0)
        img = (x * 255.0 + 0.5).astype(np.uint8)
        if blur:
            img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.4, 1.0))
        if jpeg:
            quality = int(rng.integers(60, 96))
            ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
            img = cv2.imdecode(enc, cv2.IMREAD_UNCHANGED) if ok else img
        out[i] = img
    return out
