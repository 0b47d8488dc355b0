"""How much of a keyframe's view earlier depth keyframes already saw (``keyframes.skip_covered``).

A keyframe whose view the map already covers adds little to the mesh and costs a full depth
step (completion + MVS + fusion). The test is geometric and cheap (no depth network, no map
query): a grid of the reference's pixels is lifted to 3D at the depth of the nearest sparse
observation (the tracker's landmarks, the only depth known before MVS), and a grid point is
covered when it projects inside enough of the earlier depth keyframes, in front of them, at a
similar distance (so it was seen at a similar resolution).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from smapkit.core.geometry import invert_pose, project, transform_points
from smapkit.core.types import Keyframe

MIN_OBSERVATIONS = 8
"""A reference with fewer sparse observations is never called covered (its depth is unknown)."""


def grid_points(keyframe: Keyframe, grid: tuple[int, int]) -> np.ndarray | None:
    """World points (G, 3) of a ``grid`` = (columns, rows) of the keyframe's pixels, each at the
    depth of its nearest sparse observation; None with fewer than ``MIN_OBSERVATIONS``."""
    obs, cam = keyframe.observations, keyframe.camera
    good = np.isfinite(obs.depth) & (obs.depth > 0)
    if int(good.sum()) < MIN_OBSERVATIONS:
        return None
    uv_obs, depth_obs = np.asarray(obs.uv, np.float64)[good], np.asarray(obs.depth, np.float64)[good]
    cols, rows = grid
    u, v = np.meshgrid((np.arange(cols) + 0.5) * cam.width / cols, (np.arange(rows) + 0.5) * cam.height / rows)
    uv = np.stack([u.ravel(), v.ravel()], axis=1)                              # (G, 2)
    nearest = np.argmin(((uv[:, None, :] - uv_obs[None, :, :]) ** 2).sum(-1), axis=1)
    z = depth_obs[nearest]
    cam_points = np.stack([(uv[:, 0] - cam.cx) / cam.fx * z, (uv[:, 1] - cam.cy) / cam.fy * z, z], axis=1)
    return transform_points(np.asarray(keyframe.world_T_cam, np.float64), cam_points)


def view_coverage(reference: Keyframe, mapped: Sequence[Keyframe], grid: tuple[int, int] = (12, 9),
                  min_views: int = 2, max_depth_ratio: float = 1.5) -> float:
    """Share in [0, 1] of the reference's grid points that at least ``min_views`` of ``mapped``
    see: inside the image, in front of the camera, at a depth within ``max_depth_ratio`` of the
    reference's own. 0.0 when the reference has too few sparse observations to tell."""
    world = grid_points(reference, grid)
    if world is None or not mapped:
        return 0.0
    z_ref = transform_points(invert_pose(np.asarray(reference.world_T_cam, np.float64)), world)[:, 2]
    views = np.zeros(len(world), np.int64)
    for kf in mapped:
        cam = kf.camera
        uv, z = project(transform_points(invert_pose(np.asarray(kf.world_T_cam, np.float64)), world), cam)
        inside = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        similar = (z < max_depth_ratio * z_ref) & (z * max_depth_ratio > z_ref)
        views += inside & similar
    return float(np.mean(views >= min_views))
