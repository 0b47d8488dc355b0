"""``tracker=groundtruth``: ground-truth poses and the paper's simulated VIO sparse points.

This is SimpleMapping's protocol for training and evaluating the MVS network alone (paper,
"Training Dataset"): poses are the dataset's ground truth, and each keyframe carries sparse
points that imitate those of a running VIO.

**Poses.** ``frame.gt_world_T_cam``, unchanged by default. With ``pose_sigma_t`` or
``pose_sigma_deg`` above 0 the reported pose is ``world_T_cam @ [Exp(r) | dt]``, ``r ~ N(0,
pose_sigma_deg)`` and ``dt ~ N(0, pose_sigma_t)`` drawn per frame from their own generator: the
error of a real tracker between keyframes, which the MVS and the fusion then see (the sparse
points and the keyframes' ``gt_world_T_cam`` stay those of the exact pose). A frame without it is reported with
``ok=False`` and the last ground-truth pose (identity before the first), never becomes a
keyframe, and is counted in ``counts["no_gt_pose"]``. If the first ``max_leading_without_gt``
frames all lack it, or the stream ends without any, :class:`SmapkitError` is raised: the
dataset has no ground truth and this tracker cannot work on it.

**Keyframes.** The first frame with a pose, then every frame whose combined pose distance
(:func:`smapkit.core.geometry.pose_distance`) to the last keyframe is ``>= keyframe_distance``
(DeepVideoMVS's buffer rule, 0.1). A keyframe without ``gt_depth`` gets no points
(``counts["no_gt_depth"]``).

**Sparse points** (the noise model, all draws from one ``seed``-ed generator):

1. FAST corners (OpenCV, ``fast_threshold``, non-maximum suppression) on the gray image;
   among the corners with valid ground-truth depth the ``num_points`` highest scores are
   kept: pixels ``uv0`` (N, 2), depths ``d0 = gt_depth[v, u]``.
2. Per keyframe (shared by its points): intrinsics ``fx, fy += N(0, sigma_f)``,
   ``cx, cy += N(0, sigma_c)``, and the pose ``world_T_cam' = world_T_cam @ [Exp(r) | dt]``
   with ``r ~ N(0, sigma_R)`` (degrees, per axis) and ``dt ~ N(0, sigma_t)`` (metres, per
   axis, in the camera frame).
3. Per point: ``uv1 = uv0 + N(0, sigma_uv)`` (per axis), ``d1 = d0 + N(0, sigma_d)``.
4. The "VIO landmark estimate" ``X = world_T_cam' @ (d1 K'^-1 [uv1, 1])``, i.e.
   back-projected with the noisy intrinsics and pose.
5. The observation is ``X`` projected into the *true* keyframe camera: ``(uv, depth)``.
   Points that land behind the camera or outside the image are dropped
   (``counts["dropped_points"]``).

The paper gives ``sigma_f = 0.1 mm`` without a pixel pitch; smapkit reads it as 0.1 *pixels*
(the order of ``sigma_c``). For a physical value set ``sigma_f = 0.1 / pitch_mm`` (EuRoC's
6 um pixels: 16.7 px, which would move the image border by ~10 px).

The implementation (corners, noise) is :mod:`smapkit.training.simulation`, shared with the training
app so that networks train on exactly these points.

Effect of the paper's defaults: ``sigma_d = 0.45 m`` dominates (about 22 % of a 2 m depth;
the paper's Table III keeps it at 0.45 for training and tests 0.6-0.8); ``sigma_uv = 3 px``
places each depth 3-4 px away from its corner; the pose and intrinsics sigmas move points by
well under a pixel.

**Reprojection error.** A VIO reports the residual of a landmark under its *own* estimate of
the camera; the simulated tracker's estimate is the noisy camera of step 2, under which the
noisy landmark ``X`` projects exactly to ``uv1``. ``reproj_error`` is therefore the distance
between the reported pixel ``uv`` (``X`` in the true camera) and ``uv1``: the effect of the
pose and intrinsics noise, well under a pixel with the paper's sigmas. The ``sigma_uv`` shift
models a landmark misplaced in the image, which no residual of the tracker can see. So the
pipeline's paper filter (<= 2 px) keeps the simulated points, and the network gets the
paper's 250 points in the MVS-alone protocol (as in its training).

**Landmarks.** The noise-free corners ``world_T_cam @ (d0 K^-1 [uv0, 1])`` are matched to a
table of world-point landmarks: each point takes the id of the nearest unused landmark whose
projection into the keyframe lies within ``match_radius_px`` and whose depth agrees with
``d0`` within ``match_depth_tol`` (relative); otherwise it founds a new landmark at its
noise-free position. Shared ids give :class:`KeyframeMap` its covisibility weights.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import invert_pose, perturb_pose, pose_distance, project, transform_points
from smapkit.core.interfaces import KeyframeMap, PluginSpec, Tracker
from smapkit.training.simulation import (SparseNoise, detect_corners, noise_of,  # noqa: F401 (re-exported)
                                        simulate_vio_points)
from smapkit.core.types import Frame, Keyframe, Observations, PinholeCamera, SensorRig, TrackingResult

log = logging.getLogger(__name__)


@dataclass
class GroundTruthTrackerConfig(SparseNoise):
    """Ground-truth poses with SimpleMapping's simulated noisy sparse points: the noise settings
    are :class:`~smapkit.training.simulation.SparseNoise`'s (``num_points``, ``fast_threshold``,
    ``sigma_f``, ``sigma_c``, ``sigma_R``, ``sigma_t``, ``sigma_d``, ``sigma_uv``)."""

    keyframe_distance: float = 0.1
    """New keyframe when the pose distance to the last one reaches this (DeepVideoMVS: 0.1)."""
    match_radius_px: float = 3.0
    """Landmark association: projection within this many pixels of the corner."""
    match_depth_tol: float = 0.05
    """Landmark association: relative depth agreement."""
    max_leading_without_gt: int = 200
    """Fail when this many first frames all lack a ground-truth pose."""
    pose_sigma_t: float = 0.0
    """Error of the reported pose, metres per axis (camera frame), per frame; 0: exact."""
    pose_sigma_deg: float = 0.0
    """Error of the reported pose, degrees per axis, per frame; 0: exact."""
    seed: int = 0
    """Seed of the noise generator."""


class GroundTruthTracker(Tracker):
    """Ground-truth poses, DeepVideoMVS keyframes, simulated VIO points; see the module."""

    #: declared to smapkit.testing: the oracle, it needs each frame's ground-truth pose and depth
    reads_ground_truth = True

    def __init__(self, config: GroundTruthTrackerConfig | None = None) -> None:
        self.config = config or GroundTruthTrackerConfig()
        cfg = self.config
        if min(cfg.num_points, cfg.keyframe_distance, cfg.pose_sigma_t, cfg.pose_sigma_deg) < 0:
            raise SmapkitError("tracker=groundtruth: num_points, keyframe_distance, pose_sigma_t and "
                               "pose_sigma_deg must be >= 0")
        self._reset()

    def _reset(self) -> None:
        self.rng = np.random.default_rng(self.config.seed)
        self.pose_rng = np.random.default_rng([self.config.seed, 1])   # apart: the points stay the same
        self.counts = {"no_gt_pose": 0, "no_gt_depth": 0, "dropped_points": 0}
        self.landmarks_world = np.zeros((0, 3))
        self._frames = 0
        self._last_pose: np.ndarray | None = None
        self._last_keyframe_pose: np.ndarray | None = None
        self._next_keyframe_id = 0

    def start(self, rig: SensorRig, keyframe_map: KeyframeMap) -> None:
        super().start(rig, keyframe_map)
        self._reset()

    def track(self, frame: Frame) -> TrackingResult:
        if not hasattr(self, "keyframe_map"):
            raise SmapkitError("tracker=groundtruth: call start(rig, keyframe_map) before track()")
        self._frames += 1
        if frame.gt_world_T_cam is None:
            self.counts["no_gt_pose"] += 1
            if self._last_pose is None and self._frames >= self.config.max_leading_without_gt:
                raise SmapkitError(self._no_gt_message())
            pose = np.eye(4) if self._last_pose is None else self._last_pose.copy()
            return TrackingResult(frame.index, frame.timestamp_ns, pose, ok=False)
        pose = self._reported(np.array(frame.gt_world_T_cam, np.float64))
        self._last_pose = pose
        keyframe = None
        if (self._last_keyframe_pose is None or pose_distance(
                invert_pose(self._last_keyframe_pose) @ pose)[0] >= self.config.keyframe_distance):
            keyframe = self._make_keyframe(frame, pose)
            self.keyframe_map.add(keyframe)
            self._last_keyframe_pose = pose
        return TrackingResult(frame.index, frame.timestamp_ns, pose.copy(), ok=True, keyframe=keyframe)

    def _reported(self, gt_pose: np.ndarray) -> np.ndarray:
        """The pose this tracker reports for a ground-truth ``world_T_cam`` (4, 4)."""
        cfg = self.config
        if cfg.pose_sigma_t == 0 and cfg.pose_sigma_deg == 0:
            return gt_pose
        return perturb_pose(gt_pose, self.pose_rng, cfg.pose_sigma_t, cfg.pose_sigma_deg)

    def finish(self) -> None:
        if self._frames and self._last_pose is None:
            raise SmapkitError(self._no_gt_message())
        missing = {k: v for k, v in self.counts.items() if v and k != "dropped_points"}
        if missing:
            log.warning("tracker=groundtruth: frames without %s",
                        ", ".join(f"{k[3:]}: {v}" for k, v in missing.items()))
        log.info("tracker=groundtruth: %d noisy points left the image or the camera and were dropped",
                 self.counts["dropped_points"])

    def _no_gt_message(self) -> str:
        return (f"tracker=groundtruth: none of the first {self._frames} frames has a ground-truth "
                "pose (frame.gt_world_T_cam is None); use a dataset with ground truth or another tracker")

    def _make_keyframe(self, frame: Frame, pose: np.ndarray) -> Keyframe:
        observations = Observations.empty()
        if frame.gt_depth is None:
            self.counts["no_gt_depth"] += 1
        else:
            observations = self._observe(frame, np.array(frame.gt_world_T_cam, np.float64))
        keyframe = Keyframe(self._next_keyframe_id, frame.index, frame.timestamp_ns, frame.image,
                            frame.camera, pose.copy(), observations, frame.gt_depth,
                            np.array(frame.gt_world_T_cam, np.float64))
        self._next_keyframe_id += 1
        return keyframe

    def _observe(self, frame: Frame, pose: np.ndarray) -> Observations:
        cfg, camera = self.config, frame.camera
        depth = np.asarray(frame.gt_depth, np.float32)
        if depth.shape != frame.image.shape[:2]:
            raise SmapkitError(f"tracker=groundtruth: frame {frame.index} has gt_depth of shape "
                               f"{depth.shape} but an image of {frame.image.shape[:2]}; the dataset "
                               "must give depth registered to the image")
        uv0 = detect_corners(frame.image, depth, cfg.num_points, cfg.fast_threshold)
        if len(uv0) == 0:
            return Observations.empty()
        u0, v0 = np.round(uv0).astype(np.int64).T
        d0 = depth[v0, u0].astype(np.float64)
        ids = self._associate(uv0, d0, camera, pose)
        points = simulate_vio_points(uv0, d0, camera, pose, noise_of(cfg), self.rng)
        uv, z, reproj = points.uv, points.depth, points.residual
        keep = ((z > 0) & (uv[:, 0] > -0.5) & (uv[:, 0] < camera.width - 0.5)
                & (uv[:, 1] > -0.5) & (uv[:, 1] < camera.height - 0.5))
        self.counts["dropped_points"] += int((~keep).sum())
        return Observations(uv[keep].astype(np.float32), z[keep].astype(np.float32),
                            reproj[keep].astype(np.float32), ids[keep].astype(np.int64))

    def _associate(self, uv0: np.ndarray, d0: np.ndarray, camera: PinholeCamera,
                   pose: np.ndarray) -> np.ndarray:
        """Landmark id (N,) of each noise-free corner; unmatched corners found new landmarks."""
        from scipy.spatial import cKDTree

        cfg = self.config
        n = len(d0)
        ids = np.full(n, -1, np.int64)
        if len(self.landmarks_world):
            luv, lz = project(transform_points(invert_pose(pose), self.landmarks_world), camera)
            visible = np.flatnonzero((lz > 0) & (luv[:, 0] >= -cfg.match_radius_px)
                                     & (luv[:, 0] < camera.width + cfg.match_radius_px)
                                     & (luv[:, 1] >= -cfg.match_radius_px)
                                     & (luv[:, 1] < camera.height + cfg.match_radius_px))
            if visible.size:
                near = cKDTree(luv[visible]).query_ball_point(uv0, cfg.match_radius_px)
                pairs = []
                for i, cands in enumerate(near):
                    for j in visible[np.asarray(cands, np.int64)]:
                        if abs(lz[j] - d0[i]) <= cfg.match_depth_tol * d0[i]:
                            pairs.append((float(np.linalg.norm(luv[j] - uv0[i])), i, int(j)))
                used: set[int] = set()
                for _, i, j in sorted(pairs):
                    if ids[i] < 0 and j not in used:
                        ids[i] = j
                        used.add(j)
        new = np.flatnonzero(ids < 0)
        if new.size:
            points_cam = np.stack([(uv0[new, 0] - camera.cx) / camera.fx * d0[new],
                                   (uv0[new, 1] - camera.cy) / camera.fy * d0[new], d0[new]], axis=1)
            ids[new] = len(self.landmarks_world) + np.arange(new.size)
            self.landmarks_world = np.concatenate([self.landmarks_world,
                                                   transform_points(pose, points_cam)])
        return ids


SPEC = PluginSpec(name="groundtruth", config=GroundTruthTrackerConfig,
                  description="ground-truth poses with the paper's simulated noisy sparse points",
                  target=GroundTruthTracker)
