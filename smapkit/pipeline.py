"""The mapping pipeline: tracking, then keyframe selection, completion, MVS and fusion.

In parallel mode (the paper's layout) three threads run joined by bounded queues:
tracking -> dense depth (selection, sparse depth, completion, MVS) -> fusion, so fusion
runs one step behind the network. Sequential mode runs the same steps inline, in order,
and is deterministic. A full queue makes the producer wait: no keyframe is dropped.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from smapkit.geometry import sparse_depth_map
from smapkit.interfaces import (Dataset, DepthCompleter, Fuser, KeyframeMap, KeyframeSelector,
                                MVSNet, Tracker)
from smapkit.types import DepthPrediction, DepthPrior, Keyframe, Mesh, TrackingResult

log = logging.getLogger(__name__)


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

    def mean_ms(self) -> dict[str, float]:
        with self._lock:
            return {k: float(np.mean(v)) for k, v in self.records.items() if v}


class Observer(Protocol):
    """Live hooks (viewers, progress bars). Called from the stage threads; keep them quick."""

    def on_tracked(self, result: TrackingResult) -> None: ...
    def on_depth(self, keyframe: Keyframe, prediction: DepthPrediction) -> None: ...
    def on_mesh(self, mesh: Mesh) -> None: ...


@dataclass
class MappedKeyframe:
    """A keyframe that went through MVS: its snapshot, sparse depth, prior and prediction."""

    keyframe: Keyframe
    source_ids: tuple[int, ...]
    sparse_depth: np.ndarray
    prior: DepthPrior
    prediction: DepthPrediction


@dataclass
class RunResult:
    """Everything a run produced (the outputs module writes it to disk)."""

    timestamps_ns: list[int] = field(default_factory=list)
    world_T_cam: list[np.ndarray] = field(default_factory=list)
    tracking_ok: list[bool] = field(default_factory=list)
    mapped: list[MappedKeyframe] = field(default_factory=list)
    keyframes_total: int = 0
    mesh: Mesh | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    interrupted: bool = False

    @property
    def frames(self) -> int:
        return len(self.timestamps_ns)

    @property
    def sensor_duration_s(self) -> float:
        if len(self.timestamps_ns) < 2:
            return 0.0
        return (self.timestamps_ns[-1] - self.timestamps_ns[0]) * 1e-9


_DONE = object()


class Pipeline:
    """Runs one dataset through the five stages.

    Args:
        parallel: threads and bounded queues (True) or the deterministic inline order.
        queue_size: bound of each inter-stage queue.
        sparse_max_depth, sparse_max_reproj_error: the paper's sparse-depth filter (5 m, 2 px).
        mesh_every: extract a mesh for observers every N fusions (0 = never during the run).
        max_frames: stop after this many frames.
        on_keyframe: called in the fusion thread with each fused keyframe (e.g. to write it).
    """

    def __init__(self, dataset: Dataset, tracker: Tracker, selector: KeyframeSelector,
                 completer: DepthCompleter, mvs: MVSNet, fuser: Fuser, *, parallel: bool = True,
                 queue_size: int = 4, sparse_max_depth: float = 5.0,
                 sparse_max_reproj_error: float = 2.0, mesh_every: int = 5,
                 max_frames: int | None = None, observers: list[Observer] = (),
                 on_keyframe: Callable[[MappedKeyframe], None] | None = None) -> None:
        self.dataset, self.tracker, self.selector = dataset, tracker, selector
        self.completer, self.mvs, self.fuser = completer, mvs, fuser
        self.parallel, self.queue_size = parallel, max(1, queue_size)
        self.sparse_max_depth, self.sparse_max_reproj_error = sparse_max_depth, sparse_max_reproj_error
        self.mesh_every, self.max_frames = mesh_every, max_frames
        self.observers = list(observers)
        self.on_keyframe = on_keyframe
        self.keyframe_map = KeyframeMap()
        self.timer = StageTimer()
        self.result = RunResult()
        self._stop = threading.Event()
        self._errors: list[BaseException] = []
        self._fusions = 0

    # --- the three steps -------------------------------------------------------------
    def _track(self, frame) -> TrackingResult:
        with self.timer.time("tracking"):
            res = self.tracker.track(frame)
        self.result.timestamps_ns.append(res.timestamp_ns)
        self.result.world_T_cam.append(np.asarray(res.world_T_cam, np.float64))
        self.result.tracking_ok.append(bool(res.ok))
        if res.keyframe is not None:
            self.result.keyframes_total += 1
        for ob in self.observers:
            ob.on_tracked(res)
        return res

    def _dense_depth(self, keyframe_id: int) -> MappedKeyframe | None:
        with self.timer.time("selection"):
            window = self.selector.select(self.keyframe_map, keyframe_id)
        if window is None:
            return None
        ref = window.reference
        sparse = sparse_depth_map(ref.observations, ref.camera, self.sparse_max_depth,
                                  self.sparse_max_reproj_error)
        with self.timer.time("completion"):
            prior = self.completer.complete(ref.image, sparse, ref.camera)
        with self.timer.time("mvs"):
            prediction = self.mvs.predict(window, prior)
        if prediction.depth.shape != (ref.camera.height, ref.camera.width):
            raise ValueError(f"{type(self.mvs).__name__} returned depth of shape "
                             f"{prediction.depth.shape}, expected {(ref.camera.height, ref.camera.width)}")
        for ob in self.observers:
            ob.on_depth(ref, prediction)
        return MappedKeyframe(ref, tuple(s.keyframe_id for s in window.sources), sparse, prior, prediction)

    def _fuse(self, mapped: MappedKeyframe) -> None:
        kf = mapped.keyframe
        world_T_cam = self.keyframe_map.get(kf.keyframe_id).world_T_cam  # latest (refined) pose
        with self.timer.time("fusion"):
            self.fuser.integrate(mapped.prediction.depth, kf.image, kf.camera, world_T_cam)
        self.result.mapped.append(mapped)
        self._fusions += 1
        if self.on_keyframe is not None:
            self.on_keyframe(mapped)
        if self.observers and self.mesh_every > 0 and self._fusions % self.mesh_every == 0:
            with self.timer.time("meshing"):
                mesh = self.fuser.extract_mesh()
            for ob in self.observers:
                ob.on_mesh(mesh)

    # --- drivers ---------------------------------------------------------------------
    def _frames(self):
        for i, frame in enumerate(self.dataset):
            if self._stop.is_set() or (self.max_frames is not None and i >= self.max_frames):
                return
            yield frame

    def run(self) -> RunResult:
        """Process the whole dataset.

        Ctrl-C stops reading frames; the keyframes already queued are still mapped and fused
        (in parallel mode), and the result is marked ``interrupted``. A second Ctrl-C drops
        the queued keyframes and stops at once.
        """
        self.tracker.start(self.dataset.rig, self.keyframe_map)
        t0 = time.perf_counter()
        try:
            if self.parallel:
                self._run_parallel()
            else:
                self._run_sequential()
        except KeyboardInterrupt:
            log.warning("interrupted: stopping and writing what was mapped so far")
            self._stop.set()
            self.result.interrupted = True
        finally:
            self.tracker.finish()
        with self.timer.time("meshing"):
            self.result.mesh = self.fuser.extract_mesh()
        self.result.wall_s = time.perf_counter() - t0
        self.result.timings_ms = self.timer.mean_ms()
        return self.result

    def _run_sequential(self) -> None:
        for frame in self._frames():
            res = self._track(frame)
            if res.keyframe is not None:
                mapped = self._dense_depth(res.keyframe.keyframe_id)
                if mapped is not None:
                    self._fuse(mapped)

    def _worker(self, name: str, inbox: queue.Queue, step, outbox: queue.Queue | None) -> threading.Thread:
        def loop():
            try:
                while True:
                    item = inbox.get()
                    if item is _DONE:
                        break
                    if self._stop.is_set():
                        continue  # drain so the producer never blocks
                    out = step(item)
                    if outbox is not None and out is not None:
                        self._put(outbox, out)
            except BaseException as exc:  # surfaced in the main thread
                self._errors.append(exc)
                self._stop.set()
                while inbox.get() is not _DONE:
                    pass
            finally:
                if outbox is not None:
                    outbox.put(_DONE)
        thread = threading.Thread(target=loop, name=f"smapkit-{name}", daemon=True)
        thread.start()
        return thread

    def _put(self, q: queue.Queue, item) -> None:
        while True:
            try:
                q.put(item, timeout=0.1)
                return
            except queue.Full:
                if self._stop.is_set():
                    return

    def _run_parallel(self) -> None:
        to_depth: queue.Queue = queue.Queue(self.queue_size)
        to_fusion: queue.Queue = queue.Queue(self.queue_size)
        threads = [self._worker("depth", to_depth, self._dense_depth, to_fusion),
                   self._worker("fusion", to_fusion, self._fuse, None)]
        try:
            try:
                for frame in self._frames():
                    if self._stop.is_set():
                        break
                    res = self._track(frame)
                    if res.keyframe is not None:
                        self._put(to_depth, res.keyframe.keyframe_id)
            except KeyboardInterrupt:
                self.result.interrupted = True
                log.warning("interrupted: no more frames; mapping the %d queued keyframes "
                            "(Ctrl-C again to stop now)", to_depth.qsize())
        except BaseException:
            self._stop.set()
            raise
        finally:
            self._close(to_depth, threads)
        if self._errors:
            raise self._errors[0]

    def _close(self, first: queue.Queue, threads: list[threading.Thread]) -> None:
        """Send the end marker down the queues and wait for the workers; a Ctrl-C while
        waiting makes them drop what is left."""
        delivered = False
        while not delivered or any(t.is_alive() for t in threads):
            try:
                if not delivered:
                    first.put(_DONE)  # the workers drain, so this returns
                    delivered = True
                for thread in threads:
                    thread.join(timeout=0.2)
            except KeyboardInterrupt:
                log.warning("interrupted again: dropping the queued keyframes")
                self._stop.set()
                self.result.interrupted = True
