"""Payload types passed between stages.

Conventions (the contract: docs/architecture.md, "Payloads"): poses are 4x4 float64
``world_T_cam`` (camera-to-world), depth is float32 metres with 0 = invalid, images are HxWx3
uint8 RGB or HxW uint8 gray, timestamps are integer nanoseconds.

Ground truth (``gt_depth``, ``gt_world_T_cam`` of :class:`Frame` and :class:`Keyframe`) is for
scoring and for oracles that declare ``reads_ground_truth``: :func:`without_ground_truth` is
the one place it is removed, used by the pipeline, ``keyframe_windows(ground_truth=False)``
(adaptation) and the shared suites.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics of an image of ``width`` x ``height`` pixels.

    ``distortion`` holds OpenCV radial-tangential coefficients ``(k1, k2, p1, p2[, k3])``
    of the raw sensor; frames handed to stages are undistorted and carry ``()``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()

    @property
    def K(self) -> np.ndarray:
        """3x3 float64 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int, distortion=()) -> "PinholeCamera":
        K = np.asarray(K, dtype=np.float64)
        return cls(int(width), int(height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                   float(K[1, 2]), tuple(float(d) for d in distortion))

    def scaled(self, width: int, height: int) -> "PinholeCamera":
        """Intrinsics of the same camera resized to ``width`` x ``height`` (pixel-centre aligned)."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(width, height, self.fx * sx, self.fy * sy,
                             (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, self.distortion)

    def undistorted(self) -> "PinholeCamera":
        return replace(self, distortion=())


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise densities, as in EuRoC's ``imu0/sensor.yaml``."""

    gyro_noise_density: float = 1.6968e-04   # rad / s / sqrt(Hz)
    gyro_random_walk: float = 1.9393e-05     # rad / s^2 / sqrt(Hz)
    accel_noise_density: float = 2.0e-03     # m / s^2 / sqrt(Hz)
    accel_random_walk: float = 3.0e-03       # m / s^3 / sqrt(Hz)
    rate_hz: float = 200.0


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading in the body (IMU) frame: ``gyro`` rad/s (3,), ``accel`` m/s^2 (3,)."""

    timestamp_ns: int
    gyro: np.ndarray
    accel: np.ndarray


@dataclass(frozen=True)
class SensorRig:
    """Calibration of a camera(-IMU) rig. ``imu_T_cam`` is EuRoC's ``T_BS`` of cam0."""

    camera: PinholeCamera
    imu_T_cam: np.ndarray = field(default_factory=lambda: np.eye(4))
    imu_noise: ImuNoise | None = None
    gravity_world: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))


@dataclass(frozen=True)
class Frame:
    """One camera frame with the IMU samples since the previous frame.

    Attributes:
        index: position in the stream, 0-based.
        image: HxWx3 uint8 RGB or HxW uint8 gray, undistorted to ``camera``.
        imu: samples with ``prev_frame_ts < t <= timestamp_ns``.
        gt_world_T_cam: 4x4 ground-truth pose when the dataset has one.
        gt_depth: HxW float32 metres when the dataset has it, on ``camera``'s pixel grid (a
            separate depth camera's maps are resampled into it; see ``Dataset.depth_camera``).
    """

    index: int
    timestamp_ns: int
    image: np.ndarray
    camera: PinholeCamera
    imu: tuple[ImuSample, ...] = ()
    gt_world_T_cam: np.ndarray | None = None
    gt_depth: np.ndarray | None = None


@dataclass(frozen=True)
class Observations:
    """Landmarks seen by one keyframe: ``uv`` (N, 2) pixels, ``depth`` (N,) metres in the
    keyframe's camera, ``reproj_error`` (N,) pixels, ``landmark_ids`` (N,) int64."""

    uv: np.ndarray
    depth: np.ndarray
    reproj_error: np.ndarray
    landmark_ids: np.ndarray

    @classmethod
    def empty(cls) -> "Observations":
        return cls(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros(0, np.float32),
                   np.zeros(0, np.int64))

    def __len__(self) -> int:
        return int(self.depth.shape[0])


@dataclass(frozen=True)
class Keyframe:
    """A tracking keyframe: a snapshot of its image, pose and landmark observations."""

    keyframe_id: int
    frame_index: int
    timestamp_ns: int
    image: np.ndarray
    camera: PinholeCamera
    world_T_cam: np.ndarray
    observations: Observations
    gt_depth: np.ndarray | None = None
    gt_world_T_cam: np.ndarray | None = None


@dataclass(frozen=True)
class TrackingResult:
    """What a tracker says about one frame. ``keyframe`` is set when it made one.

    ``recovered``: results of earlier frames whose pose the tracker could only give now, oldest
    first, each replacing what was said of that frame before (``gtsam_vio``: the frames of its
    start window, posed once it initialises, and every frame since, posed again after a
    history refinement). They may carry keyframes, made before this one;
    :meth:`keyframes` lists them all. They reach back at most the tracker's
    ``Tracker.recovers_frames`` frames (docs/architecture.md, "Tracking results").
    """

    frame_index: int
    timestamp_ns: int
    world_T_cam: np.ndarray
    ok: bool = True
    keyframe: Keyframe | None = None
    recovered: tuple["TrackingResult", ...] = ()

    def keyframes(self) -> list[Keyframe]:
        """The keyframes this result adds, oldest first: those of ``recovered``, then its own."""
        made = [r.keyframe for r in self.recovered if r.keyframe is not None]
        return made + ([self.keyframe] if self.keyframe is not None else [])


@dataclass(frozen=True)
class KeyframeWindow:
    """Input of the MVS stage: a reference keyframe and its source keyframes."""

    reference: Keyframe
    sources: tuple[Keyframe, ...]


@dataclass(frozen=True)
class DepthPrior:
    """Output of a depth completer.

    Attributes:
        depth: HxW float32 metres at the reference camera's resolution (0 = no prior).
        decoder_features: data for the MVS that declares ``requires_decoder_features``, from a
            completer that declares ``provides_decoder_features`` (``completer=spa`` for
            ``mvs=spa``): the completion decoder's five feature maps, finest first, each a
            float torch tensor (1, C_i, H_i, W_i) with ``H_i = H / 2**i``, ``W_i = W / 2**i``
            (i = 0..4) at the completer's working resolution H x W, on its device
            (``completer=spa``: C = 12, 24, 48, 64, 96). None when the completer gives none.
    """

    depth: np.ndarray
    decoder_features: tuple[torch.Tensor, ...] | None = None


@dataclass(frozen=True)
class DepthPrediction:
    """Output of an MVS network: HxW float32 metres (0 = invalid) at the reference camera's
    resolution, and an optional HxW float32 confidence in [0, 1]."""

    depth: np.ndarray
    confidence: np.ndarray | None = None


@dataclass
class Mesh:
    """Triangle mesh: ``vertices`` (N, 3) float, ``triangles`` (M, 3) int, ``vertex_colors``
    (N, 3) float in [0, 1] or None."""

    vertices: np.ndarray
    triangles: np.ndarray
    vertex_colors: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.vertices.shape[0])


def without_ground_truth(item):
    """``item`` (a :class:`Frame`, :class:`Keyframe`, :class:`KeyframeWindow` or
    :class:`TrackingResult`) with ``gt_depth`` and ``gt_world_T_cam`` set to None (for a
    window: of every keyframe; for a tracking result: of its keyframes, recovered ones too).
    The one helper that strips ground truth: what the pipeline, adaptation and the suites
    hand to plugins."""
    if isinstance(item, KeyframeWindow):
        return KeyframeWindow(without_ground_truth(item.reference),
                              tuple(without_ground_truth(s) for s in item.sources))
    if isinstance(item, TrackingResult):
        if item.keyframe is None and not item.recovered:
            return item
        return replace(item, keyframe=None if item.keyframe is None else without_ground_truth(item.keyframe),
                       recovered=tuple(without_ground_truth(r) for r in item.recovered))
    if item.gt_depth is None and item.gt_world_T_cam is None:
        return item
    return replace(item, gt_depth=None, gt_world_T_cam=None)


def per_frame(results: list[TrackingResult]) -> list[TrackingResult]:
    """One result a frame, in frame order, as a run keeps them: a ``recovered`` result
    replaces the one said of its frame before."""
    final: dict[int, TrackingResult] = {}
    for res in results:
        for earlier in res.recovered:
            final[earlier.frame_index] = earlier
        final[res.frame_index] = res
    return [final[i] for i in sorted(final)]
