"""Mesh metrics in the TransformerFusion protocol (used by SimpleMapping).

1. Sample points uniformly (area-weighted) on the predicted mesh (the paper: 800K points).
2. Cull the ground-truth points to what the cameras saw (frustum, depth range, and
   optionally occlusion against per-view depth maps).
3. Nearest-neighbour distances both ways, capped at ``max_dist`` (1 m):
   accuracy = mean pred->GT, completeness = mean GT->pred, chamfer = their mean,
   precision / recall = share of pred / GT points closer than ``threshold`` (5 cm),
   F-score = 2PR / (P + R).
   Predicted points outside the observed volume (``pred_mask`` False) are left out of
   accuracy and precision only; completeness and recall use every predicted point.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from smapkit.core.geometry import invert_pose
from smapkit.core.types import Mesh, PinholeCamera


def triangle_areas(mesh: Mesh) -> np.ndarray:
    """(M,) float64 area of each triangle of ``mesh`` (square metres)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    tri = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def sample_mesh_points(mesh: Mesh, n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """(n, 3) float64 points uniform over the surface of ``mesh`` (area-weighted); the same
    ``rng`` (or seed) gives the same points."""
    rng = np.random.default_rng(rng)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    tri = np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)
    if len(tri) == 0:
        raise ValueError("the mesh has no triangles to sample")
    a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    area = triangle_areas(mesh)
    total = area.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("the mesh has zero surface area")
    face = rng.choice(len(tri), size=int(n), p=area / total)
    r1 = np.sqrt(rng.random(int(n)))[:, None]
    r2 = rng.random(int(n))[:, None]
    return (1 - r1) * a[face] + r1 * (1 - r2) * b[face] + r1 * r2 * c[face]


def cull_to_frustums(points: np.ndarray, cameras: Sequence[PinholeCamera] | PinholeCamera,
                     world_T_cams: np.ndarray, max_depth: float = 5.0,
                     depth_maps: Sequence[np.ndarray] | None = None, min_depth: float = 1e-3,
                     occlusion_tolerance: float = 0.05, max_views: int | None = 300) -> np.ndarray:
    """Which points at least one camera saw.

    A point is seen by view k when it lies in front of the camera with depth in
    ``(min_depth, max_depth]``, projects inside the image, and, when ``depth_maps`` are given,
    is not behind the surface: ``z <= depth_maps[k][v, u] + occlusion_tolerance`` at a pixel
    with valid (> 0) depth (pixels without depth count as unobserved).

    Args:
        points: (N, 3) world points.
        cameras: one camera for every view, or a list of K.
        world_T_cams: (K, 4, 4) camera-to-world poses.
        depth_maps: K HxW float32 depth maps (metres) at the cameras' resolutions.
        max_views: evenly subsample the views to at most this many (None = all).

    Returns:
        (N,) bool mask.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    poses = np.asarray(world_T_cams, dtype=np.float64).reshape(-1, 4, 4)
    k_all = len(poses)
    cams = [cameras] * k_all if isinstance(cameras, PinholeCamera) else list(cameras)
    if len(cams) != k_all or (depth_maps is not None and len(depth_maps) != k_all):
        raise ValueError(f"{k_all} poses but {len(cams)} cameras"
                         + ("" if depth_maps is None else f" and {len(depth_maps)} depth maps"))
    views = np.arange(k_all)
    if max_views is not None and k_all > max_views:
        views = np.unique(np.round(np.linspace(0, k_all - 1, max_views)).astype(np.int64))
    seen = np.zeros(len(pts), bool)
    for k in views:
        todo = np.nonzero(~seen)[0]
        if len(todo) == 0:
            break
        p = _transform(invert_pose(poses[k]), pts[todo])
        z = p[:, 2]
        front = (z > min_depth) & (z <= max_depth)
        cam = cams[k]
        zs = np.where(front, z, 1.0)
        u = np.round(cam.fx * p[:, 0] / zs + cam.cx)
        v = np.round(cam.fy * p[:, 1] / zs + cam.cy)
        ok = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        if depth_maps is not None:
            idx = np.nonzero(ok)[0]
            d = np.asarray(depth_maps[k])[v[idx].astype(np.int64), u[idx].astype(np.int64)]
            ok[idx] = (d > 0) & (z[idx] <= d + occlusion_tolerance)
        seen[todo[ok]] = True
    return seen


def mesh_metrics(pred_points: np.ndarray, gt_points: np.ndarray, threshold: float = 0.05,
                 max_dist: float = 1.0, pred_mask: np.ndarray | None = None) -> dict:
    """Accuracy / completeness / chamfer (metres) and precision / recall / F-score ([0, 1]).

    Args:
        pred_points: (N, 3) points sampled on the prediction.
        gt_points: (M, 3) ground-truth points (already culled).
        threshold: distance below which a point counts as correct (precision / recall).
        max_dist: distances are capped here before averaging.
        pred_mask: (N,) bool, predicted points inside the observed volume (accuracy and
            precision use only these; None = all). When no predicted point is inside,
            accuracy is ``max_dist`` and precision 0 (the worst values, not a gap).
    """
    pred = np.asarray(pred_points, dtype=np.float64).reshape(-1, 3)
    gt = np.asarray(gt_points, dtype=np.float64).reshape(-1, 3)
    if len(pred) == 0 or len(gt) == 0:
        raise ValueError(f"need points on both sides, got {len(pred)} predicted and {len(gt)} GT")
    d_pred, _ = cKDTree(gt).query(pred, k=1, distance_upper_bound=max_dist, workers=-1)
    d_gt, _ = cKDTree(pred).query(gt, k=1, distance_upper_bound=max_dist, workers=-1)
    d_pred = np.minimum(d_pred, max_dist)
    d_gt = np.minimum(d_gt, max_dist)
    if pred_mask is not None:
        pred_mask = np.asarray(pred_mask, bool).reshape(-1)
        if len(pred_mask) != len(pred):
            raise ValueError(f"pred_mask has {len(pred_mask)} entries for {len(pred)} points")
        d_pred = d_pred[pred_mask]
    accuracy = float(np.mean(d_pred)) if len(d_pred) else max_dist
    precision = float(np.mean(d_pred < threshold)) if len(d_pred) else 0.0
    completeness = float(np.mean(d_gt))
    recall = float(np.mean(d_gt < threshold))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"accuracy_m": accuracy, "completeness_m": completeness,
            "chamfer_m": 0.5 * (accuracy + completeness), "precision": precision,
            "recall": recall, "fscore": float(fscore), "threshold_m": float(threshold)}


def align_points(points: np.ndarray, transform: np.ndarray | None) -> np.ndarray:
    """Apply a 4x4 SE3 or Sim3 (scale folded into the 3x3 block) to (N, 3) points."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if transform is None:
        return pts
    return _transform(np.asarray(transform, dtype=np.float64), pts)


def _transform(M: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``pts @ M[:3, :3].T + M[:3, 3]`` without BLAS: a (N,3)x(3,3) BLAS call can be 10x
    slower than einsum on a busy machine (thread contention)."""
    return np.einsum("ij,nj->ni", M[:3, :3], pts) + M[:3, 3]


def evaluate_mesh(mesh: Mesh, gt_points: np.ndarray, n_samples: int = 800_000,
                  rng: np.random.Generator | int | None = 0, threshold: float = 0.05,
                  max_dist: float = 1.0, pred_transform: np.ndarray | None = None,
                  cameras: Sequence[PinholeCamera] | PinholeCamera | None = None,
                  world_T_cams: np.ndarray | None = None, max_depth: float = 5.0,
                  depth_maps: Sequence[np.ndarray] | None = None) -> dict:
    """The whole protocol on a predicted mesh.

    Samples ``n_samples`` points on ``mesh``, moves them by ``pred_transform`` (4x4, e.g. the
    trajectory alignment ``gt_T_est``), culls ``gt_points`` to the views given by
    ``cameras`` / ``world_T_cams`` (ground-truth poses; no culling when None) and masks the
    predicted points outside those views for accuracy / precision.
    """
    pred = align_points(sample_mesh_points(mesh, n_samples, rng), pred_transform)
    gt = np.asarray(gt_points, dtype=np.float64).reshape(-1, 3)
    pred_mask = None
    if cameras is not None and world_T_cams is not None:
        gt = gt[cull_to_frustums(gt, cameras, world_T_cams, max_depth, depth_maps)]
        pred_mask = cull_to_frustums(pred, cameras, world_T_cams, max_depth, depth_maps)
        if len(gt) == 0:
            raise ValueError("no ground-truth point lies inside the cameras' views")
    return mesh_metrics(pred, gt, threshold, max_dist, pred_mask)
