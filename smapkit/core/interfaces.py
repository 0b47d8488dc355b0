"""The stage interfaces every plugin implements, and the shared keyframe map.

A plugin is a config dataclass plus the class it builds, tied together by a
:class:`PluginSpec` that an entry point exposes (see :mod:`smapkit.core.registry`). The
contract is docs/architecture.md. Besides the abstract methods, the interfaces declare the
optional capabilities the framework reads as class attributes with their defaults (a plugin
overrides them); the optional methods are the protocols of :mod:`smapkit.core.capabilities`.
"""
from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterator

import numpy as np

from smapkit.core.types import (DepthPrediction, DepthPrior, Frame, Keyframe, KeyframeWindow, Mesh,
                                PinholeCamera, SensorRig, TrackingResult, without_ground_truth)


@dataclass(frozen=True)
class PluginSpec:
    """What an entry point exposes: ``name`` (the config choice), the ``config`` dataclass,
    a one-line ``description``, and ``target``, a callable ``target(config) -> instance``
    given as an object or a ``"module:attr"`` string so heavy imports wait for the call."""

    name: str
    config: type
    description: str
    target: Callable[..., Any] | str


class Dataset(ABC):
    """A time-ordered stream of frames with calibration and any ground truth."""

    name: str = "dataset"

    @property
    @abstractmethod
    def rig(self) -> SensorRig:
        """Calibration of the camera (undistorted) and the IMU."""

    @property
    def depth_camera(self) -> PinholeCamera:
        """The camera the sensor's depth maps were taken with (default: ``rig.camera``).

        Informational: ``Frame.gt_depth`` always lies on ``Frame.camera``'s grid. A loader
        whose depth comes from another camera at the same pose (7-Scenes' Kinect,
        ``dataset=folder`` with ``K_depth.txt``) resamples it into the colour camera.
        """
        return self.rig.camera

    @abstractmethod
    def __len__(self) -> int:
        """Number of frames the stream yields."""

    @abstractmethod
    def __iter__(self) -> Iterator[Frame]:
        """Frames in time order, each carrying the IMU samples since the previous one."""

    def iter_frames(self, gt_depth: bool = True) -> Iterator[Frame]:
        """The stream of :meth:`__iter__`; ``gt_depth=False`` lets a loader leave
        ``Frame.gt_depth`` unread (None) and give it on demand with :meth:`gt_depth_at`, so
        a run reads the depth maps of its keyframes only. The default ignores the flag:
        its frames carry their depth, and :meth:`gt_depth_at` has none to add."""
        return iter(self)

    def gt_depth_at(self, timestamp_ns: int) -> np.ndarray | None:
        """``Frame.gt_depth`` of the frame at ``timestamp_ns`` that ``iter_frames(gt_depth=False)``
        left unread (HxW float32 metres), or None (no depth, or the stream already carried it)."""
        return None

    def groundtruth_trajectory(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(timestamps_ns (N,), world_T_cam (N, 4, 4))`` of the camera, or None."""
        return None

    def groundtruth_points(self) -> np.ndarray | None:
        """(N, 3) float64 points on the true surface (for mesh evaluation), or None."""
        return None

    @property
    def skipped(self) -> dict[str, int]:
        """Counts of documented skips (bad rows, unreadable images) by reason."""
        return {}


class KeyframeMap:
    """The one map shared by tracking and mapping, behind one lock.

    The tracker adds keyframes and may refine their poses (bundle adjustment); the
    selector reads consistent snapshots. Covisibility weights count shared landmarks.

    Memory stays bounded on long runs: :meth:`release_before` drops the image and the
    ground-truth depth of keyframes that can no longer be MVS sources (the pipeline calls it
    with the selector's :attr:`KeyframeSelector.history`); their pose, observations and
    covisibility stay, and a released keyframe's ``image`` and ``gt_depth`` are None.

    With ``keep_ground_truth=False`` (the pipeline's map) keyframes are stored without
    ``gt_depth`` and ``gt_world_T_cam`` even when a tracker that reads the ground truth adds
    them with it, so the selector, completer, MVS and fuser never see it.

    A tracker may add a keyframe ``provisional``: its pose is about to be corrected (a
    visual-inertial start whose metric scale a later batch fixes). Its depth is predicted at
    once, but the pipeline fuses it only when the tracker calls :meth:`settle` (at its pose
    then, the depth scaled with its window; ``smapkit.mapping.steps``), or at the end of the run.
    """

    def __init__(self, keep_ground_truth: bool = True) -> None:
        self.keep_ground_truth = keep_ground_truth
        self._lock = threading.RLock()
        self._keyframes: dict[int, Keyframe] = {}
        self._covisibility: dict[int, dict[int, int]] = {}
        self._seen_by: dict[int, set[int]] = {}   # landmark id -> ids of the keyframes seeing it
        self._position: dict[int, int] = {}       # keyframe id -> insertion position
        self._order: list[int] = []               # insertion position -> keyframe id
        self._released = 0                        # positions below this hold no image
        self._provisional: set[int] = set()       # ids whose fusion waits for settle()

    def add(self, keyframe: Keyframe, provisional: bool = False) -> None:
        """Store ``keyframe`` and count landmarks it shares with every stored keyframe.

        Costs O(its landmarks x keyframes per landmark) through a landmark index, not
        O(stored keyframes), so a long run does not slow down as keyframes accumulate.
        ``provisional``: see the class docstring.
        """
        if not self.keep_ground_truth:
            keyframe = without_ground_truth(keyframe)
        with self._lock:
            kid = keyframe.keyframe_id
            if provisional:
                self._provisional.add(kid)
            new_ids = set(keyframe.observations.landmark_ids.tolist())
            counts: dict[int, int] = {}
            for lid in new_ids:
                for other in self._seen_by.get(lid, ()):
                    counts[other] = counts.get(other, 0) + 1
            weights = {other: counts[other] for other in sorted(counts, key=self._position.__getitem__)}
            for other, shared in weights.items():
                self._covisibility.setdefault(other, {})[kid] = shared
            if kid in self._keyframes:  # replaced: index its new landmarks instead
                for lid in self._keyframes[kid].observations.landmark_ids.tolist():
                    self._seen_by.get(lid, set()).discard(kid)
            for lid in new_ids:
                self._seen_by.setdefault(lid, set()).add(kid)
            if kid not in self._position:
                self._position[kid] = len(self._order)
                self._order.append(kid)
            self._covisibility[kid] = weights
            self._keyframes[kid] = _released(keyframe) if self._position[kid] < self._released else keyframe

    def release_before(self, keyframe_id: int, history: int) -> int:
        """Drop the image and ground-truth depth of every keyframe inserted more than
        ``history`` keyframes before ``keyframe_id``; returns how many were released.

        Call it when ``keyframe_id`` is the oldest keyframe that will still be a reference:
        sources come from the ``history`` keyframes before a reference, so no later window
        needs the released images. Costs O(newly released keyframes).
        """
        with self._lock:
            end = self._position[keyframe_id] - max(0, int(history))
            released = 0
            while self._released < end:
                kid = self._order[self._released]
                kf = self._keyframes[kid]
                if kf.image is not None or kf.gt_depth is not None:
                    self._keyframes[kid] = _released(kf)
                    released += 1
                self._released += 1
            return released

    def images_held(self) -> int:
        """Number of stored keyframes that still hold their image."""
        with self._lock:
            return sum(1 for kid in self._order[self._released:] if self._keyframes[kid].image is not None)

    def set_covisibility(self, a: int, b: int, weight: int) -> None:
        """Override the covisibility weight of keyframes ``a`` and ``b`` (symmetric)."""
        with self._lock:
            self._covisibility.setdefault(a, {})[b] = weight
            self._covisibility.setdefault(b, {})[a] = weight

    def update_pose(self, keyframe_id: int, world_T_cam: np.ndarray) -> None:
        with self._lock:
            kf = self._keyframes[keyframe_id]
            self._keyframes[keyframe_id] = replace(kf, world_T_cam=np.array(world_T_cam, np.float64))

    def settle(self, keyframe_ids=None) -> None:
        """The provisional keyframes ``keyframe_ids`` (all when None) have their final poses."""
        with self._lock:
            if keyframe_ids is None:
                self._provisional.clear()
            else:
                self._provisional.difference_update(keyframe_ids)

    def is_provisional(self, keyframe_id: int) -> bool:
        with self._lock:
            return keyframe_id in self._provisional

    def get(self, keyframe_id: int) -> Keyframe:
        with self._lock:
            return self._keyframes[keyframe_id]

    def ids(self) -> list[int]:
        """Keyframe ids in insertion order (oldest first)."""
        with self._lock:
            return list(self._keyframes)

    def covisibility(self, keyframe_id: int) -> dict[int, int]:
        """``{other_id: shared landmark count}`` for ``keyframe_id``."""
        with self._lock:
            return dict(self._covisibility.get(keyframe_id, {}))

    def __len__(self) -> int:
        with self._lock:
            return len(self._keyframes)


def _released(keyframe: Keyframe) -> Keyframe:
    return replace(keyframe, image=None, gt_depth=None)


class Tracker(ABC):
    """Estimates a metric pose per frame and decides which frames become keyframes.

    Optional methods the framework calls when present: ``stats()`` and ``stage_timing_ms()``
    (:class:`~smapkit.core.capabilities.PluginStats`, :class:`~smapkit.core.capabilities.StageTiming`).
    """

    reads_ground_truth: bool = False
    """True for an oracle that needs ``frame.gt_world_T_cam`` / ``frame.gt_depth``
    (``tracker=groundtruth``): only such a tracker is handed frames with their ground truth
    (:func:`~smapkit.core.capabilities.handed_to`); every other plugin gets None there."""

    scale_observable: bool = True
    """False for an up-to-scale tracker: a run scores it with Sim3 when
    ``evaluation.trajectory_align`` is the default se3, and the suite aligns with Sim3."""

    trajectory_align: str = "se3"
    """The alignment its poses need to be compared with ground truth (``"sim3"``: up to
    scale); read by the tracker suite and the VIO benchmark."""

    claims_accuracy: bool = True
    """False: the tracker suite does not score its poses."""

    recovers_frames: int = 0
    """How many frames back a result's ``TrackingResult.recovered`` may reach (0: it never
    recovers frames). The pipeline keeps the scorer's ground truth of that many frames."""

    own_process: bool = False
    """True: with ``pipeline.tracker_process=auto`` (the default) the pipeline runs the tracker
    in a child process (:mod:`smapkit.mapping.tracker_process`), for a tracker whose library
    holds the interpreter lock while it computes (GTSAM's bindings do)."""

    def start(self, rig: SensorRig, keyframe_map: KeyframeMap) -> None:
        """Called once before the first frame; keyframes go into ``keyframe_map``."""
        self.rig = rig
        self.keyframe_map = keyframe_map

    @abstractmethod
    def track(self, frame: Frame) -> TrackingResult:
        """Track one frame. A new keyframe is added to the map and returned in the result."""

    def finish(self) -> None:
        """Called after the last frame (flush a backend, join threads)."""


class KeyframeSelector(ABC):
    """Chooses the reference keyframe and its source keyframes for MVS."""

    history: int | None = None
    """How far back sources may come from: only the ``history`` keyframes inserted just
    before the reference can be sources. The pipeline then drops the images of older
    keyframes (bounded memory on long runs); None (the default) keeps every image."""

    @abstractmethod
    def select(self, keyframe_map: KeyframeMap, reference_id: int) -> KeyframeWindow | None:
        """Window for the new keyframe ``reference_id``, or None when MVS should wait."""


def keyframe_windows(dataset: Dataset, tracker: Tracker, selector: KeyframeSelector,
                     max_frames: int | None = None, ground_truth: bool = True) -> Iterator[KeyframeWindow]:
    """The windows a mapping run would send to MVS: ``tracker`` over the first ``max_frames``
    frames of ``dataset`` (all when None), ``selector`` on each new keyframe; windows the
    selector declines (None) are skipped. The tracker is started and finished here.

    ``ground_truth=True`` (training tuples, tests): the tracker gets the frames as they are
    and the windows' keyframes keep whatever ground truth the tracker put in them.
    ``ground_truth=False`` (adaptation): as in a mapping run, only a tracker declaring
    ``reads_ground_truth`` gets the frames' ground truth, and no window carries any."""
    from smapkit.core.capabilities import handed_to

    keyframe_map = KeyframeMap(keep_ground_truth=ground_truth)
    tracker.start(dataset.rig, keyframe_map)
    for i, frame in enumerate(dataset):
        if max_frames is not None and i >= max_frames:
            break
        result = tracker.track(frame if ground_truth else handed_to(tracker, frame))
        for keyframe in result.keyframes():
            window = selector.select(keyframe_map, keyframe.keyframe_id)
            if window is not None:
                yield window
    tracker.finish()


class DepthCompleter(ABC):
    """Densifies the sparse depth of one image (single view)."""

    gives_prior: bool = True
    """False: it returns no prior, and its depth must then be all zeros (``completer=none``)."""

    provides_decoder_features: bool = False
    """True: its priors carry :attr:`DepthPrior.decoder_features` (``completer=spa``)."""

    concurrent: bool = False
    """True: ``complete`` may run on several threads at once (it changes no state), so
    ``pipeline.depth_workers`` can map keyframes side by side."""

    @abstractmethod
    def complete(self, image: np.ndarray, sparse_depth: np.ndarray,
                 camera: PinholeCamera) -> DepthPrior:
        """``image`` HxW(x3) uint8, ``sparse_depth`` HxW float32 (0 = none) -> dense prior."""


class MVSNet(ABC):
    """Predicts the dense depth of a reference keyframe from a window of keyframes.

    Optional method: ``adapt(windows, completer, options, out_path)``, self-supervised
    fine-tuning for ``python -m smapkit.adapt`` (:class:`~smapkit.core.capabilities.AdaptableMVS`).
    """

    claims_accuracy: bool = True
    """False: built from the prior (``mvs=prior``); the suite then asks its AbsRel to be at
    most 1.02 x the prior's instead of clearly better."""

    requires_decoder_features: bool = False
    """True: it needs priors with :attr:`DepthPrior.decoder_features` (``mvs=spa``); a run
    refuses a completer that does not declare ``provides_decoder_features``, and the suite
    gives it such a completer."""

    concurrent: bool = False
    """True: ``predict`` may run on several threads at once (it changes no state), so
    ``pipeline.depth_workers`` can map keyframes side by side."""

    @abstractmethod
    def predict(self, window: KeyframeWindow, prior: DepthPrior | None) -> DepthPrediction:
        """Depth of ``window.reference`` at its camera's resolution."""


class Fuser(ABC):
    """Fuses posed depth maps into a map and extracts a mesh.

    Optional methods: ``save(folder)`` and ``load(folder)`` for checkpoints and ``+resume``
    (:class:`~smapkit.core.capabilities.SavableFuser`); ``live_mesh()``, the observers' meshes
    from a thread beside the one integrating (:class:`~smapkit.core.capabilities.LiveMeshing`).
    """

    @abstractmethod
    def integrate(self, depth: np.ndarray, image: np.ndarray, camera: PinholeCamera,
                  world_T_cam: np.ndarray, confidence: np.ndarray | None = None) -> None:
        """Fuse HxW float32 ``depth`` (0 = skip) with colours from ``image``; ``confidence``
        (HxW float32 in [0, 1], the MVS confidence, or None) may weight or filter pixels."""

    @abstractmethod
    def extract_mesh(self) -> Mesh:
        """The current surface (marching cubes), vertex-coloured."""

    def render_depth(self, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
        """HxW float32 depth of the fused surface seen from ``world_T_cam`` (0 = no hit)."""
        from smapkit.core.geometry import render_mesh_depth
        return render_mesh_depth(self.extract_mesh(), camera, world_T_cam)
