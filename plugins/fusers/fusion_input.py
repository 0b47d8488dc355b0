"""Checks and conversions of a fuser's per-frame input, shared by the TSDF fusers.

Policy (one bad frame never corrupts the map):

- a malformed call (depth not HxW, intrinsics whose aspect ratio does not match the depth
  map, a colour image of another shape) raises :class:`SmapkitError` with one line;
- a frame whose pose is not a finite rigid transform, or that has no valid depth pixel
  (all zero, NaN, inf, negative or out of range), is skipped, logged and counted;
- single NaN / inf / negative pixels are dropped from the frame and counted.
"""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass

import cv2
import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.mapping.policy import is_rigid
from smapkit.core.types import PinholeCamera

log = logging.getLogger(__name__)


@dataclass
class TSDFOptions:
    """The TSDF parameters both fusers share (their configs extend it)."""

    voxel_size: float = 0.02
    """Voxel edge in metres (the paper uses 0.01; 0.02 keeps a 2-core CPU near real time)."""
    block_resolution: int = 8
    """Voxels per block edge (paper: 8)."""
    sdf_trunc: float = 0.08
    """Truncation distance of the signed distance, metres: 4 voxels (the paper's 0.15 is in the
    ``*_paper`` presets). On the VIO's tuning sequences 0.06 / 0.08 / 0.15 map at mean mesh F
    0.777 / 0.776 / 0.755 (benchmarks/results/vio_mapping_trunc.md), on the validation rooms
    with exact poses at 0.845 / 0.837 / 0.806 (knobs_trunc.md); of the two that tie with the VIO
    the wider keeps more margin for pose and depth error, which real recordings have more of."""
    depth_min: float = 0.1
    """Depth below this (metres) is not fused."""
    depth_max: float = 5.0
    """Depth above this (metres) is not fused."""
    max_weight: float = 64.0
    """Cap of the per-voxel weight (paper: 64); 0 = no cap."""
    min_confidence: float = 0.0
    """Pixels with an MVS confidence below this are not fused (when a confidence is given)."""
    edge_threshold: float = 0.0
    """Drop pixels whose 3x3 depth range exceeds this fraction of their depth (0 = off)."""


def camera_for_depth(camera: PinholeCamera, depth_shape: tuple[int, int], who: str) -> PinholeCamera:
    """``camera`` rescaled to the depth map's size; SmapkitError when it cannot be."""
    h, w = depth_shape
    if (camera.width, camera.height) == (w, h):
        cam = camera
    else:
        if abs(camera.width / camera.height - w / h) > 0.02 * (w / h):
            raise SmapkitError(f"{who}: depth map is {w}x{h} but the camera is {camera.width}x{camera.height} "
                               f"(another aspect ratio); pass the intrinsics of the depth map")
        cam = camera.scaled(w, h)
    if not (cam.fx > 0 and cam.fy > 0 and np.isfinite([cam.fx, cam.fy, cam.cx, cam.cy]).all()):
        raise SmapkitError(f"{who}: focal lengths must be positive and finite, got fx={cam.fx} fy={cam.fy}")
    return cam


class FrameChecker:
    """Cleans one frame's depth and counts what was dropped (``skipped``, by reason)."""

    def __init__(self, who: str, depth_min: float, depth_max: float) -> None:
        self.who, self.depth_min, self.depth_max = who, float(depth_min), float(depth_max)
        self.skipped: Counter = Counter()

    def depth_and_valid(self, depth: np.ndarray, world_T_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(depth HxW float32 with 0 at invalid pixels, valid HxW bool)``, or None for a
        frame to skip (logged and counted)."""
        depth = np.asarray(depth)
        if depth.ndim != 2 or depth.size == 0:
            raise SmapkitError(f"{self.who}: depth must be a non-empty HxW array, got shape {depth.shape}")
        depth = depth.astype(np.float32, copy=False)
        if not is_rigid(world_T_cam):
            return self._skip("frames_bad_pose", "the pose is not a finite rigid 4x4 transform")
        finite = np.isfinite(depth)
        nonfinite = int(depth.size - finite.sum())
        negative = int((depth[finite] < 0).sum())
        if nonfinite:
            self.skipped["pixels_nonfinite_depth"] += nonfinite
        if negative:
            self.skipped["pixels_negative_depth"] += negative
        valid = finite & (depth >= self.depth_min) & (depth <= self.depth_max)
        if not valid.any():
            return self._skip("frames_no_valid_depth", f"no depth pixel in [{self.depth_min}, {self.depth_max}] m")
        return np.where(valid, depth, 0.0).astype(np.float32), valid

    def _skip(self, reason: str, why: str) -> None:
        self.skipped[reason] += 1
        log.warning("%s: frame skipped: %s (%s: %d so far)", self.who, why, reason, self.skipped[reason])
        return None


def depth_edges(depth: np.ndarray, valid: np.ndarray, threshold: float) -> np.ndarray:
    """HxW bool: pixels whose 3x3 neighbourhood jumps by more than ``threshold`` times their
    depth: the mixed-depth pixels at occlusion boundaries (invalid neighbours are ignored)."""
    d = np.where(valid, depth, 0.0).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    high = cv2.dilate(d, kernel)
    low = cv2.erode(np.where(valid, d, np.float32(np.inf)).astype(np.float32), kernel)
    return valid & ((high - low) > threshold * d)


def rgb_float(image: np.ndarray, width: int, height: int, who: str) -> np.ndarray:
    """HxW or HxWx3 uint8 (or float in [0, 1]) -> ``height`` x ``width`` x 3 float32 RGB in [0, 1]."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3:
        raise SmapkitError(f"{who}: image must be HxW or HxWx3, got shape {image.shape}")
    if image.shape[:2] != (height, width):
        shrink = image.shape[1] > width
        image = cv2.resize(image, (width, height),
                           interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    scale = 255.0 if image.dtype == np.uint8 else 1.0
    return np.ascontiguousarray(image.astype(np.float32) / scale)
