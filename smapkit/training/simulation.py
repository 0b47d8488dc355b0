"""The paper's simulated VIO sparse points, one implementation for run time and training.

``tracker=groundtruth`` attaches these points to its keyframes, and the training app draws
them afresh for every training tuple (``python -m smapkit.train``), so a network is trained
on exactly the points it meets in the paper's MVS-alone protocol. The noise model (paper,
"Training Dataset"; the steps are documented in :mod:`smapkit_plugins.trackers.groundtruth`):
FAST corners, the strongest ``num_points`` with valid depth; per keyframe noise on the
intrinsics and the pose; per point noise on the pixel and the depth; the noisy landmark is
back-projected with the noisy camera and observed in the true camera.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from smapkit.core.geometry import invert_pose, make_pose, project, so3_exp, transform_points
from smapkit.core.types import PinholeCamera


@dataclass
class SparseNoise:
    """Noise of the simulated VIO points (defaults: the paper's). The configs that draw these
    points extend it (``tracker=groundtruth``'s, the training app's ``data``), so its fields
    are their settings (``tracker.num_points``, ``data.sigma_d``, ...)."""

    num_points: int = 250    # FAST corners kept per keyframe, strongest first (paper: 250)
    fast_threshold: int = 10  # OpenCV FAST intensity threshold
    sigma_f: float = 0.1     # focal length, pixels (the paper's "0.1 mm", read as pixels)
    sigma_c: float = 0.1     # principal point, pixels
    sigma_R: float = 0.01    # orientation, degrees per axis
    sigma_t: float = 0.005   # translation, metres per axis
    sigma_d: float = 0.45    # depth, metres (the paper's default)
    sigma_uv: float = 3.0    # pixel position, pixels per axis
    sigma_d_rel: float = 0.0
    """Depth noise of every point as a fraction of its depth (0: none, the paper's). A VIO's
    triangulated landmarks err in proportion to their depth."""
    sigma_d_share: float = 1.0
    """Share of the points whose depth also gets ``sigma_d`` (the paper's: all). A VIO's
    landmarks are mostly precise with a few badly off (``conf/sparse/vio_like.yaml``)."""


def noise_of(config) -> SparseNoise:
    """The :class:`SparseNoise` of a config that extends it (a dataclass or its DictConfig);
    ValueError naming the field when a value is out of range."""
    noise = SparseNoise(**{f.name: getattr(config, f.name) for f in dataclasses.fields(SparseNoise)})
    if not 0.0 <= noise.sigma_d_share <= 1.0:
        raise ValueError(f"sigma_d_share={noise.sigma_d_share} must be in [0, 1]")
    if noise.num_points < 1:
        raise ValueError(f"num_points={noise.num_points} must be >= 1")
    for f in dataclasses.fields(SparseNoise):
        if f.name.startswith("sigma") and getattr(noise, f.name) < 0:
            raise ValueError(f"{f.name}={getattr(noise, f.name)} must be >= 0")
    return noise


def detect_corners(image: np.ndarray, depth: np.ndarray, num_points: int,
                   threshold: int = 10) -> np.ndarray:
    """The ``num_points`` strongest FAST corners with valid depth: (N, 2) float64 pixels."""
    import cv2

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    detector = cv2.FastFeatureDetector_create(threshold=int(threshold), nonmaxSuppression=True)
    keypoints = detector.detect(np.ascontiguousarray(gray, np.uint8), None)
    if not keypoints:
        return np.zeros((0, 2))
    uv = np.array([kp.pt for kp in keypoints], np.float64)
    score = np.array([kp.response for kp in keypoints], np.float64)
    u, v = np.round(uv).astype(np.int64).T
    d = depth[v, u]
    keep = np.isfinite(d) & (d > 0)
    uv, score = uv[keep], score[keep]
    order = np.argsort(-score, kind="stable")[:num_points]
    return uv[order]


@dataclass(frozen=True)
class SimulatedPoints:
    """Noisy observations in the true camera: ``uv`` (N, 2), ``depth`` (N,), and
    ``residual`` (N,) px: the distance between ``uv`` and the landmark's projection under the
    tracker's own (noisy) camera estimate, i.e. what a bundle adjustment would report."""

    uv: np.ndarray
    depth: np.ndarray
    residual: np.ndarray


def simulate_vio_points(uv0: np.ndarray, depth0: np.ndarray, camera: PinholeCamera,
                        world_T_cam: np.ndarray, noise: SparseNoise,
                        rng: np.random.Generator) -> SimulatedPoints:
    """Noisy observations of points ``uv0`` (N, 2) at depths ``depth0`` (N,); nothing is dropped."""
    n = len(depth0)

    def draw(sigma: float, shape) -> np.ndarray:
        return rng.normal(0.0, sigma, shape) if sigma > 0 else np.zeros(shape)

    fx, fy = np.array([camera.fx, camera.fy]) + draw(noise.sigma_f, 2)
    cx, cy = np.array([camera.cx, camera.cy]) + draw(noise.sigma_c, 2)
    rot = draw(np.deg2rad(noise.sigma_R), 3)
    dt = draw(noise.sigma_t, 3)
    noisy_world_T_cam = world_T_cam @ make_pose(so3_exp(rot), dt)
    uv1 = uv0 + draw(noise.sigma_uv, (n, 2))
    d1 = depth0 * (1.0 + draw(noise.sigma_d_rel, n))
    if noise.sigma_d_share >= 1.0:            # the paper's: every point (the same draws as before)
        d1 = d1 + draw(noise.sigma_d, n)
    else:
        gross = rng.random(n) < noise.sigma_d_share
        d1 = d1 + np.where(gross, draw(noise.sigma_d, n), 0.0)
    points_cam = np.stack([(uv1[:, 0] - cx) / fx * d1, (uv1[:, 1] - cy) / fy * d1, d1], axis=1)
    points_world = transform_points(noisy_world_T_cam, points_cam)
    uv, z = project(transform_points(invert_pose(world_T_cam), points_world), camera)
    return SimulatedPoints(uv, z, np.linalg.norm(uv - uv1, axis=1))


def simulate_sparse_depth(image: np.ndarray, depth: np.ndarray, camera: PinholeCamera,
                          noise: SparseNoise, rng: np.random.Generator,
                          max_depth: float = 5.0, max_residual: float = 2.0) -> np.ndarray:
    """HxW float32 sparse depth of one view as the pipeline builds it from simulated points
    (FAST corners, noise, the paper's filter: depth <= ``max_depth``, residual <= ``max_residual``)."""
    from smapkit.core.geometry import sparse_depth_map
    from smapkit.core.types import Observations

    uv0 = detect_corners(image, depth, noise.num_points, noise.fast_threshold)
    if len(uv0) == 0:
        return np.zeros(depth.shape, np.float32)
    u0, v0 = np.round(uv0).astype(np.int64).T
    pts = simulate_vio_points(uv0, depth[v0, u0].astype(np.float64), camera, np.eye(4), noise, rng)
    obs = Observations(pts.uv.astype(np.float32), pts.depth.astype(np.float32),
                       pts.residual.astype(np.float32), np.arange(len(pts.depth), dtype=np.int64))
    return sparse_depth_map(obs, camera, max_depth, max_residual)
