"""Score the outputs of a run against ground truth -> the ``metrics.json`` groups.

Both ``python -m smapkit`` (at the end of a run) and ``python -m smapkit.evaluate`` go
through :func:`score_run`, so a run's metrics and a re-evaluation agree.
"""
from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from smapkit.evaluation.depth import DepthAccumulator
from smapkit.io.depth import KeyframeRecord
from smapkit.evaluation.mesh import evaluate_mesh
from smapkit.core.errors import SmapkitError
from smapkit.evaluation.trajectory import (TrajectoryAlignment, align_trajectories, ate_from_alignment,
                                           rpe_from_alignment)
from smapkit.core.types import Mesh, PinholeCamera

log = logging.getLogger(__name__)


@dataclass
class GroundTruth:
    """What a dataset knows, for scoring a run. Every field may be None (that group is omitted).

    Attributes:
        trajectory: (ts_ns (N,) int64, world_T_cam (N, 4, 4)) of the camera.
        depth_by_ts: ground-truth depth (HxW float32 metres) by frame timestamp (ns).
        points: (M, 3) ground-truth surface points (mesh vertices or dense samples).
        cameras: one camera or one per view in ``camera_poses``, for culling ``points``.
        camera_poses: (K, 4, 4) ground-truth world_T_cam of the views that observed the scene.
        cull_depth_maps: K HxW depth maps for occlusion-aware culling (optional).
        max_depth: depth-metric cap in metres (EuRoC protocol: 3.0; None = no cap).
        cull_max_depth: farthest a camera is deemed to see, for culling (metres).
        name: dataset name for ``metrics.json``.
    """

    trajectory: tuple[np.ndarray, np.ndarray] | None = None
    depth_by_ts: Mapping[int, np.ndarray] | None = None
    points: np.ndarray | None = None
    cameras: Sequence[PinholeCamera] | PinholeCamera | None = None
    camera_poses: np.ndarray | None = None
    cull_depth_maps: Sequence[np.ndarray] | None = None
    max_depth: float | None = None
    cull_max_depth: float = 5.0
    name: str = ""


def score_run(trajectory: tuple[np.ndarray, np.ndarray] | None,
              keyframes: Sequence[KeyframeRecord] | None, mesh: Mesh | None, gt: GroundTruth, *,
              align: str = "se3", max_diff_s: float = 0.01, rpe_delta: int = 1,
              mesh_samples: int = 800_000, threshold: float = 0.05, max_dist: float = 1.0,
              seed: int = 0, apply_alignment: bool = True) -> dict:
    """Metrics groups of a run: ``trajectory``, ``map_poses``, ``depth``, ``depth_fused``, ``mesh``.

    Args:
        trajectory: (ts_ns (N,), world_T_cam (N, 4, 4)) estimated per frame.
        keyframes: records as returned by :func:`smapkit.io.depth.read_keyframes`.
        mesh: the reconstructed mesh in the estimate's world frame.
        gt: the ground truth.
        align: trajectory alignment "se3" (metric systems), "sim3" (monocular) or "none".
        apply_alignment: move the mesh by the trajectory alignment ``gt_T_est`` before
            scoring it (when both trajectories exist); with "sim3" the predicted depths are
            also multiplied by the alignment's scale.

    Returns:
        dict with the groups that could be computed; a group without ground truth (or with
        nothing to score) is omitted, never filled with placeholders.

    Raises:
        SmapkitError: the trajectories do not overlap in time (too few matches to align).
        ValueError: nothing of the mesh protocol is left to score (e.g. every GT point culled).
    """
    out: dict = {}
    alignment = None
    if trajectory is not None and gt.trajectory is not None:
        est_ts, est_poses = trajectory
        gt_ts, gt_poses = gt.trajectory
        alignment = align_trajectories(est_ts, est_poses, gt_ts, gt_poses, align, max_diff_s)
        group = ate_from_alignment(alignment, est_poses, gt_poses)
        if len(alignment.est_idx) > rpe_delta:
            group.update(rpe_from_alignment(alignment, est_poses, gt_poses, rpe_delta))
        out["trajectory"] = group

    if keyframes and gt.trajectory is not None:
        group = map_pose_errors(keyframes, gt.trajectory, alignment if apply_alignment else None, max_diff_s)
        if group:
            out["map_poses"] = group

    scaled = alignment is not None and align == "sim3" and apply_alignment
    depth_scale = alignment.scale if scaled else 1.0
    if keyframes and gt.depth_by_ts:
        plain = DepthAccumulator(gt.max_depth)
        fused = DepthAccumulator(gt.max_depth)
        missing = 0
        for kf in keyframes:
            gt_depth = gt.depth_by_ts.get(int(kf.timestamp_ns))
            if gt_depth is None:
                missing += 1
                continue
            plain.add(kf.depth * depth_scale, gt_depth)
            if kf.fused_depth is not None:
                fused.add(kf.fused_depth * depth_scale, gt_depth)
        if missing:
            log.warning("depth: %d of %d keyframes have no ground-truth depth at their timestamp; "
                        "skipped", missing, len(keyframes))
        for key, acc in (("depth", plain), ("depth_fused", fused)):
            if len(acc):
                out[key] = acc.result()

    if mesh is not None and gt.points is not None and not len(mesh.triangles):
        log.warning("mesh: the reconstructed mesh has no triangles; no mesh metrics")
    elif mesh is not None and gt.points is not None:
        transform = alignment.matrix if (alignment is not None and apply_alignment) else None
        cull = gt.cameras is not None and gt.camera_poses is not None
        group = evaluate_mesh(mesh, gt.points, n_samples=mesh_samples, rng=seed, threshold=threshold,
                              max_dist=max_dist, pred_transform=transform,
                              cameras=gt.cameras if cull else None,
                              world_T_cams=gt.camera_poses if cull else None,
                              max_depth=gt.cull_max_depth, depth_maps=gt.cull_depth_maps)
        group["align"] = alignment.align if transform is not None else "none"
        out["mesh"] = group
    return out


def map_pose_errors(keyframes: Sequence[KeyframeRecord], gt_trajectory: tuple[np.ndarray, np.ndarray],
                    alignment: TrajectoryAlignment | None, max_diff_s: float = 0.01) -> dict:
    """Errors of the poses the keyframes were fused at (``keyframes/poses.txt``), the poses
    the mesh is built from; a trajectory's ATE is of its final poses, which a real-time map
    never saw. Returns ``{}`` with fewer than 3 keyframes matched to the GT in time.

    Keys: ``keyframes`` (matched), ``ate_rmse_m`` (positions under ``alignment``, the frame
    the mesh is scored in; absent without one), ``sim3_ate_rmse_m`` and ``sim3_scale`` (the
    keyframes' own similarity fit to the GT: ``sim3_scale`` - 1 is the map's scale error;
    a map 2 % small reads 1.02).
    """
    by_ts = {int(k.timestamp_ns): k.world_T_cam for k in keyframes}   # in time order, one per keyframe
    ts = np.array(sorted(by_ts), np.int64)
    poses = np.stack([np.asarray(by_ts[t], np.float64) for t in ts])
    gt_ts, gt_poses = gt_trajectory
    try:
        own = align_trajectories(ts, poses, gt_ts, gt_poses, "sim3", max_diff_s)
    except SmapkitError:   # fewer than 3 keyframes at ground-truth timestamps
        return {}
    group = {"keyframes": int(len(own.est_idx))}
    if alignment is not None:
        scored = TrajectoryAlignment(own.est_idx, own.gt_idx, alignment.R, alignment.t, alignment.scale,
                                     alignment.align)
        group["ate_rmse_m"] = ate_from_alignment(scored, poses, gt_poses)["ate_rmse_m"]
    group["sim3_ate_rmse_m"] = ate_from_alignment(own, poses, gt_poses)["ate_rmse_m"]
    group["sim3_scale"] = own.scale
    return group
