"""Depth maps: reading 16-bit PNGs as metres, the check of their units on the first map, and
resampling a separate depth camera's maps into the colour camera (:class:`DepthToColour`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import cv2
import numpy as np

from smapkit.core.errors import DataError
from smapkit.core.types import PinholeCamera

#: plausible median of a depth map (m) in an indoor RGB-D dataset
DEPTH_MEDIAN_RANGE_M = (0.1, 10.0)


def read_depth(path: Path, metres_per_unit: float, invalid: Optional[int] = None) -> Optional[np.ndarray]:
    """A 16-bit depth PNG as HxW float32 metres (0 = invalid); None when missing or unreadable.

    ``invalid``: a raw value that also means "no depth" (7-Scenes uses 65535).
    """
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        return None
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(path, f"expected a single-channel 16-bit depth PNG, got {raw.dtype} "
                              f"with shape {raw.shape}")
    depth = raw.astype(np.float32) * np.float32(metres_per_unit)
    if invalid is not None:
        depth[raw == invalid] = 0.0
    return depth


def check_depth_units(depth_m: np.ndarray, path: Path, unit: str) -> None:
    """DataError when the median valid depth is outside :data:`DEPTH_MEDIAN_RANGE_M`."""
    valid = depth_m[depth_m > 0]
    if valid.size < 0.01 * depth_m.size:
        return
    median = float(np.median(valid))
    lo, hi = DEPTH_MEDIAN_RANGE_M
    if not lo <= median <= hi:
        raise DataError(path, f"median depth {median:.3f} m (read as {unit}) is implausible for an "
                              f"indoor scene (expected {lo}-{hi} m); the file is probably in other "
                              f"units (millimetres vs TUM's 1/5000 m); set check_depth_units=false "
                              f"if the scene really is that deep")


def first_depth_check(paths: Sequence[Optional[Path]], metres_per_unit: float, unit: str,
                      invalid: Optional[int] = None) -> None:
    """Run :func:`check_depth_units` on the first readable depth map of ``paths``."""
    for path in paths[:20]:
        if path is None:
            continue
        depth = read_depth(path, metres_per_unit, invalid)
        if depth is not None:
            check_depth_units(depth, path, unit)
            return


class DepthToColour:
    """Resamples depth maps of a separate depth camera into the colour camera at the same pose.

    For sensors whose depth comes from a second camera to which the dataset gives the colour
    camera's pose (7-Scenes' Kinect, a folder with ``K_depth.txt``): the two differ only in
    intrinsics and size, so the depth on a colour pixel's ray is that of the depth pixel
    ``u_d = fx_d (u - cx) / fx + cx_d`` (``v`` alike), and z is the same in both cameras (one
    centre, one optical axis). Nearest neighbour, so no depth is blended across edges; colour
    pixels outside the depth camera's view get 0. Both cameras must be undistorted.
    """

    def __init__(self, depth_camera: PinholeCamera, colour_camera: PinholeCamera) -> None:
        d, c = depth_camera, colour_camera
        u = np.floor((np.arange(c.width) - c.cx) * d.fx / c.fx + d.cx + 0.5).astype(np.int64)
        v = np.floor((np.arange(c.height) - c.cy) * d.fy / c.fy + d.cy + 0.5).astype(np.int64)
        self._u_out, self._v_out = (u < 0) | (u >= d.width), (v < 0) | (v >= d.height)
        self._u, self._v = np.clip(u, 0, d.width - 1), np.clip(v, 0, d.height - 1)
        self.depth_camera, self.colour_camera = depth_camera, colour_camera

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        out = depth[np.ix_(self._v, self._u)]
        out[self._v_out] = 0
        out[:, self._u_out] = 0
        return out
