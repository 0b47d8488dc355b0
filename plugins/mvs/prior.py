"""``mvs=prior``: the completer's dense prior passed through as the depth (no multi-view step).

This is the paper's "prior alone" row of Table 1 and 2: ``completer=interp mvs=prior`` scores
the plain interpolation of the sparse points, ``completer=spa mvs=prior`` the completion
network, through the same pipeline, scoring and fusion as every MVS row. Pixels where the
prior is 0 (no prior) stay 0 (invalid); non-finite prior pixels become 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import MVSNet, PluginSpec
from smapkit.core.types import DepthPrediction, DepthPrior, KeyframeWindow


@dataclass
class PriorMVSConfig:
    """The depth prior as the prediction (scores a completer on its own)."""

    max_depth: float = 0.0
    """Prior pixels deeper than this (m) become invalid; 0 keeps every pixel."""


class PriorMVS(MVSNet):
    """Returns ``prior.depth`` (HxW float32) of the reference keyframe unchanged."""
    concurrent = True   # no state changes per call (pipeline.depth_workers)

    claims_accuracy = False  # declared to smapkit.testing: the prior itself, not better than it

    def __init__(self, config: PriorMVSConfig | None = None) -> None:
        self.config = config or PriorMVSConfig()
        if self.config.max_depth < 0:
            raise SmapkitError(f"mvs=prior: max_depth must be >= 0, got {self.config.max_depth}")

    def predict(self, window: KeyframeWindow, prior: DepthPrior | None = None) -> DepthPrediction:
        ref = window.reference
        if prior is None:
            raise SmapkitError(f"mvs=prior: keyframe {ref.keyframe_id} came without a depth prior "
                               "(choose a completer, e.g. completer=interp)")
        depth = np.asarray(prior.depth, np.float32)
        if depth.shape != (ref.camera.height, ref.camera.width):
            raise SmapkitError(f"mvs=prior: the prior of keyframe {ref.keyframe_id} is "
                               f"{depth.shape[1]}x{depth.shape[0]}, the camera {ref.camera.width}x{ref.camera.height}")
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
        if self.config.max_depth > 0:
            depth[depth > self.config.max_depth] = 0.0
        return DepthPrediction(depth=depth)


SPEC = PluginSpec(name="prior", config=PriorMVSConfig, target=PriorMVS,
                  description="the completer's prior as the depth (scores the prior alone, Table 1 'prior' rows)")
