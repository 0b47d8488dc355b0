"""What a mapping run produces and reports: :class:`RunResult`, each :class:`MappedKeyframe`,
the :class:`StageTimer` behind ``timing_ms``, and the :class:`Observer` hooks.

The run's outputs and ``metrics.json`` (docs/architecture.md, "Run outputs") are written from
a :class:`RunResult` by :mod:`smapkit.mapping.runner` and :mod:`smapkit.mapping.export`.
"""
from __future__ import annotations

import threading
import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from smapkit.core.types import DepthPrediction, DepthPrior, Keyframe, Mesh, TrackingResult

STAGE_GROUPS = ("tracker", "keyframes", "completer", "mvs", "fuser")


class StageTimer:
    """Thread-safe wall-time records per stage, in milliseconds."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.records: dict[str, list[float]] = defaultdict(list)

    @contextmanager
    def time(self, stage: str):
        """Record the wall time of the ``with`` body under ``stage``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            ms = (time.perf_counter() - t0) * 1e3
            with self._lock:
                self.records[stage].append(ms)

    def record(self, stage: str, ms: float) -> None:
        """Record ``ms`` under ``stage`` (a time measured by the caller)."""
        with self._lock:
            self.records[stage].append(float(ms))

    def mean_ms(self) -> dict[str, float]:
        with self._lock:
            return {k: float(np.mean(v)) for k, v in self.records.items() if v}


class Observer(Protocol):
    """Live hooks (viewers, progress bars). Called from the stage threads; keep them quick.
    Like the stages, observers see no ground truth (tracking results and keyframes without
    ``gt_*``)."""

    def on_tracked(self, result: TrackingResult) -> None: ...
    def on_depth(self, keyframe: Keyframe, prediction: DepthPrediction) -> None: ...
    def on_mesh(self, mesh: Mesh) -> None: ...


@dataclass
class MappedKeyframe:
    """A keyframe that went through MVS: its snapshot, sparse depth, prior and prediction.

    ``keyframe`` is the snapshot the stages saw, so its ``gt_*`` fields are None; the
    scorer's copy of the dataset's ground truth for the keyframe's frame is kept beside it in
    ``gt_world_T_cam`` and ``gt_depth`` (None when the dataset has none), never handed to a
    stage. Once the keyframe is fused, only what the outputs and the scores need is kept: the
    image, ``sparse_depth``, ``prior`` and the prediction's confidence are dropped (None), so a
    long run holds per mapped keyframe its predicted depth, pose (the one it was fused at: the
    tracker's newest when fusion ran), camera, observations and ground truth; with
    ``pipeline.refuse_moved`` also the image and the confidence, until the final re-fusion
    (:mod:`smapkit.mapping.final_poses`). ``restored`` marks a keyframe read back from a
    checkpoint (``+resume``) rather than mapped in this run.
    """

    keyframe: Keyframe
    source_ids: tuple[int, ...]
    sparse_depth: np.ndarray | None
    prior: DepthPrior | None
    prediction: DepthPrediction
    restored: bool = False
    gt_world_T_cam: np.ndarray | None = None
    gt_depth: np.ndarray | None = None
    window_poses: np.ndarray | None = None
    """(V, 4, 4) world_T_cam of the reference and its sources (``source_ids``' order) as the
    depth was predicted with them; None for a restored keyframe."""


@dataclass
class RunResult:
    """Everything a run produced (the outputs module writes it to disk)."""

    timestamps_ns: list[int] = field(default_factory=list)
    world_T_cam: list[np.ndarray] = field(default_factory=list)
    tracking_ok: list[bool] = field(default_factory=list)
    mapped: list[MappedKeyframe] = field(default_factory=list)
    frames_corrected: int = 0
    """Rows moved with the keyframes' corrections (``pipeline.final_trajectory``)."""
    refusion: dict = field(default_factory=dict)
    held: dict = field(default_factory=dict)
    """Keyframes fused only once the tracker settled their poses (provisional in the keyframe
    map): ``keyframes``, ``scale_min``, ``scale_max`` (depth factors applied), ``scale_rejected``."""
    """``pipeline.refuse_moved``'s summary (:func:`smapkit.mapping.final_poses.refuse_at_final_poses`)."""
    keyframes_total: int = 0
    frames_read: int = 0
    recovered_frames: int = 0               # rows a later TrackingResult.recovered replaced
    recovered_ignored: int = 0              # recovered results of no known frame, or not rigid
    mesh: Mesh | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    interrupted: bool = False
    stop_reason: str | None = None          # "SIGTERM", "SIGINT", ... when interrupted
    faults: dict = field(default_factory=dict)
    backlog: dict = field(default_factory=dict)
    peak_rss_mb: float = 0.0
    latency_s: list[float] = field(default_factory=list)  # per fused keyframe: frame read -> integrated
    latency_late_s: list[float] = field(default_factory=list)  # the same, of keyframes posed after their frame
    observer_meshes: dict = field(default_factory=dict)   # meshes made for observers during the run
    playback: dict = field(default_factory=dict)  # with pipeline.playback_rate: rate, frames late, lag
    error: BaseException | None = None      # what ended the run early (also raised by run())

    @property
    def frames(self) -> int:
        return len(self.timestamps_ns)

    def tracked_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """``(timestamps_ns (M,), world_T_cam (M, 4, 4))`` of the frames tracked ``ok``: what
        ``trajectory.txt`` and ``trajectory_euroc.csv`` hold and what ``metrics.json`` scores."""
        ts = np.asarray(self.timestamps_ns, np.int64)
        poses = np.asarray(self.world_T_cam, np.float64).reshape(-1, 4, 4)
        ok = np.asarray(self.tracking_ok, bool) if len(self.tracking_ok) == len(ts) else np.ones(len(ts), bool)
        return ts[ok], poses[ok]

    @property
    def sensor_duration_s(self) -> float:
        if len(self.timestamps_ns) < 2:
            return 0.0
        return (self.timestamps_ns[-1] - self.timestamps_ns[0]) * 1e-9
