"""A template smapkit MVS plugin: the completed sparse depth, edge-preserving smoothed.

It does no stereo matching: it turns the depth completer's prior into the MVS output with a
bilateral filter (pixels are averaged with neighbours of similar depth, so depth edges stay
sharp) and a confidence that falls with the distance to the nearest sparse landmark. It is a
baseline against which a real network is swept, and a skeleton to start one from: replace
:meth:`PriorSmooth.predict`.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smapkit.core.interfaces import MVSNet, PluginSpec
from smapkit.core.types import DepthPrediction, DepthPrior, KeyframeWindow


@dataclass
class PriorSmoothConfig:
    """Settings of ``mvs=prior_smooth`` (each is a command-line override: ``mvs.sigma_px=3``)."""

    sigma_px: float = 5.0         # spatial reach of the smoothing, pixels
    sigma_depth: float = 0.1      # depth difference (m) beyond which neighbours are not averaged
    max_depth: float = 5.0        # depth beyond this (m) is set invalid (0)
    confidence_px: float = 20.0   # confidence halves this far (pixels) from the nearest landmark


class PriorSmooth(MVSNet):
    """The prior, bilateral-filtered; confidence from the landmark distance."""

    # declared to smapkit.testing: a baseline made from the prior, not more accurate than it
    # (the suite checks it is no worse); delete this line once predict() does stereo
    claims_accuracy = False

    def __init__(self, config: PriorSmoothConfig) -> None:
        self.config = config

    def predict(self, window: KeyframeWindow, prior: DepthPrior | None) -> DepthPrediction:
        """(H, W) float32 depth in metres (0 = invalid) and confidence in [0, 1] of
        ``window.reference``; ``window.sources`` are not used by this baseline."""
        ref = window.reference
        shape = (ref.camera.height, ref.camera.width)
        if prior is None:  # no completer output: nothing to refine
            return DepthPrediction(np.zeros(shape, np.float32), np.zeros(shape, np.float32))
        cfg = self.config
        depth = np.ascontiguousarray(prior.depth, np.float32)
        diameter = max(3, int(2 * round(2 * cfg.sigma_px) + 1))
        out = cv2.bilateralFilter(depth, diameter, cfg.sigma_depth, cfg.sigma_px)
        out[(depth <= 0) | (out > cfg.max_depth) | ~np.isfinite(out)] = 0.0
        return DepthPrediction(out.astype(np.float32), self._confidence(ref, shape))

    def _confidence(self, ref, shape) -> np.ndarray:
        """(H, W) float32 in [0, 1]: 1 at a landmark, 0.5 at ``confidence_px`` from it."""
        mask = np.full(shape, 255, np.uint8)
        uv = np.round(np.asarray(ref.observations.uv)).astype(int).reshape(-1, 2)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < shape[0])
        if not inside.any():
            return np.full(shape, 0.5, np.float32)
        mask[uv[inside, 1], uv[inside, 0]] = 0
        distance = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
        return (1.0 / (1.0 + distance / self.config.confidence_px)).astype(np.float32)


SPEC = PluginSpec(name="prior_smooth", config=PriorSmoothConfig,
                  description="template plugin: the completed sparse depth, edge-preserving smoothed (no stereo)",
                  target=PriorSmooth)
