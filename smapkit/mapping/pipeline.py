"""The mapping pipeline: tracking, then keyframe selection, completion, MVS and fusion.

In parallel mode (the paper's layout) three threads run joined by bounded queues:
tracking -> dense depth (selection, sparse depth, completion, MVS) -> fusion, so fusion
runs one step behind the network. Sequential mode runs the same steps inline, in order,
and is deterministic (bit-identical outputs for the same seed and config). Parallel mode
maps the same keyframes with the same depth, but a plugin whose result depends on the
fuser's state at selection time, or a ``drop_oldest`` backlog, can differ between runs.

Reliability rules (``pipeline.*`` options, counted in the result and in ``metrics.json``):

- Fault policy (``on_stage_error``): with ``skip`` (the default) a keyframe whose selection,
  completion, MVS or fusion raises, returns NaN/inf depth or depth of the wrong shape, or
  whose pose is not rigid, is logged with its id and skipped; a frame on which the tracker
  raises or returns a non-rigid pose is marked not ok, left out of the trajectory, and the
  run goes on. ``max_consecutive_failures`` failures in a row of the same stage stop the run
  with a :class:`StageError`; with ``raise`` the first failure does. A
  :class:`~smapkit.core.errors.SmapkitError` from a stage (a user error: bad configuration or
  data) is never skipped: it ends the run. Either way no new frame is read and no new
  keyframe is predicted, the keyframes already predicted are still fused, and the outputs
  built so far are kept (``Pipeline.result``) for the caller to write.
- Backlog (``backlog``): when mapping falls behind tracking and the depth queue is full,
  ``wait`` makes tracking wait (no keyframe lost; waits counted), ``drop_oldest`` drops the
  oldest queued keyframe (for live use; drops counted).
- Stops: a :class:`StopRequest` (the CLI's signal handlers) or a KeyboardInterrupt stops
  reading frames; the queued keyframes are mapped within ``grace_s`` seconds, then dropped.
  A second request drops them at once. Every worker thread is joined before
  :meth:`Pipeline.run` returns or raises, with one exception that keeps the time from a
  stop to the outputs bounded: once the grace time is over (or after a second request), a
  keyframe still in completion or MVS is not waited for; its thread ends when that call
  returns (at once, with the process, from the CLI). Fusion is always waited for, and the
  keyframes already predicted are always fused.
- Memory: images are held only for keyframes that can still be MVS sources. When a
  reference keyframe enters the depth stage, the keyframes more than the selector's
  ``history`` before it lose their image and ground-truth depth in the map
  (:meth:`KeyframeMap.release_before`); a selector without a ``history`` keeps every image.
  A fused keyframe keeps only what the outputs need (see :class:`MappedKeyframe`).
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Protocol

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import sparse_depth_map
from smapkit.core.interfaces import (Dataset, DepthCompleter, Fuser, KeyframeMap, KeyframeSelector,
                                MVSNet, Tracker)
from smapkit.mapping.policy import (Fault, FaultPolicy, StageError, StopRequest, _depth_problem,  # noqa: F401
                                     _released_sources, canonical_mesh, is_rigid, peak_rss_mb)
from smapkit.core.types import DepthPrediction, DepthPrior, Keyframe, Mesh, TrackingResult

log = logging.getLogger(__name__)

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
    """A keyframe that went through MVS: its snapshot, sparse depth, prior and prediction.

    Once the keyframe is fused, only what the outputs and the scores need is kept: the
    image, ``sparse_depth``, ``prior`` and the prediction's confidence are dropped (None),
    so a long run holds per mapped keyframe its predicted depth, pose, camera, observations
    and ground-truth depth (when the dataset has it). ``restored`` marks a keyframe read
    back from a checkpoint (``+resume``) rather than mapped in this run.
    """

    keyframe: Keyframe
    source_ids: tuple[int, ...]
    sparse_depth: np.ndarray | None
    prior: DepthPrior | None
    prediction: DepthPrediction
    restored: bool = False


@dataclass
class RunResult:
    """Everything a run produced (the outputs module writes it to disk)."""

    timestamps_ns: list[int] = field(default_factory=list)
    world_T_cam: list[np.ndarray] = field(default_factory=list)
    tracking_ok: list[bool] = field(default_factory=list)
    mapped: list[MappedKeyframe] = field(default_factory=list)
    keyframes_total: int = 0
    frames_read: int = 0
    mesh: Mesh | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    interrupted: bool = False
    stop_reason: str | None = None          # "SIGTERM", "SIGINT", ... when interrupted
    faults: dict = field(default_factory=dict)
    backlog: dict = field(default_factory=dict)
    peak_rss_mb: float = 0.0
    error: BaseException | None = None      # what ended the run early (also raised by run())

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
        on_stage_error: ``skip`` or ``raise`` (see the module docstring).
        max_consecutive_failures: failures in a row of one stage that stop the run (0 = never).
        backlog: ``wait`` or ``drop_oldest`` when the depth queue is full.
        grace_s: after a stop request, seconds left to map the queued keyframes (default: no
            limit; the CLI uses ``pipeline.grace_s``).
        stop: stop requests (signals); the pipeline polls it between frames and keyframes.
        names: plugin name per stage group, for messages (default: class names).
        checkpoint_every: call ``on_checkpoint(result)`` every N fused keyframes (0 = never).
        restored: keyframes mapped by an earlier run (``+resume``); their timestamps are not
            mapped again. ``fuser_loaded`` says whether the fuser already holds them (its
            map was loaded); otherwise their depth is fused again.
    """

    def __init__(self, dataset: Dataset, tracker: Tracker, selector: KeyframeSelector,
                 completer: DepthCompleter, mvs: MVSNet, fuser: Fuser, *, parallel: bool = True,
                 queue_size: int = 4, sparse_max_depth: float = 5.0,
                 sparse_max_reproj_error: float = 2.0, mesh_every: int = 5,
                 max_frames: int | None = None, observers: list[Observer] = (),
                 on_keyframe: Callable[[MappedKeyframe], None] | None = None,
                 on_stage_error: str = "skip", max_consecutive_failures: int = 10,
                 backlog: str = "wait", grace_s: float = float("inf"), stop: StopRequest | None = None,
                 names: dict[str, str] | None = None, checkpoint_every: int = 0,
                 on_checkpoint: Callable[[RunResult], None] | None = None,
                 restored: dict[int, DepthPrediction] | None = None, fuser_loaded: bool = False) -> None:
        if backlog not in ("wait", "drop_oldest"):
            raise ValueError(f"backlog must be 'wait' or 'drop_oldest', got {backlog!r}")
        self.dataset, self.tracker, self.selector = dataset, tracker, selector
        self.completer, self.mvs, self.fuser = completer, mvs, fuser
        self.parallel, self.queue_size = parallel, max(1, queue_size)
        self.sparse_max_depth, self.sparse_max_reproj_error = sparse_max_depth, sparse_max_reproj_error
        self.mesh_every, self.max_frames = mesh_every, max_frames
        self.observers = list(observers)
        self.on_keyframe = on_keyframe
        stages = {"tracker": tracker, "keyframes": selector, "completer": completer, "mvs": mvs,
                  "fuser": fuser}
        self.names = {g: (names or {}).get(g, type(s).__name__) for g, s in stages.items()}
        self.faults = FaultPolicy(on_stage_error, max_consecutive_failures, self.names)
        self.backlog_policy, self.grace_s = backlog, float(grace_s)
        self.stop = stop if stop is not None else StopRequest()
        self.checkpoint_every, self.on_checkpoint = max(0, int(checkpoint_every)), on_checkpoint
        self.restored = dict(restored or {})
        self.fuser_loaded = fuser_loaded
        self.keyframe_map = KeyframeMap()
        self.timer = StageTimer()
        self.result = RunResult()
        self._stop = threading.Event()       # drop whatever is queued (second request, grace over)
        self._failed = threading.Event()     # a stage raised: read no more frames, map nothing new,
                                             # but fuse what is already predicted
        self._errors: list[BaseException] = []
        self._fusions = 0
        self._backlog = {"waits": 0, "wait_s": 0.0, "dropped_keyframes": 0, "dropped_on_stop": 0,
                         "max_depth_queue": 0, "abandoned_in_progress": 0}
        self._noticed = 0                    # stop requests already logged
        self._busy: dict[str, bool] = {}     # worker name -> inside a step

    # --- the three steps -------------------------------------------------------------
    def _call(self, group: str, fn: Callable[[], Any], where: dict,
              check: Callable[[Any], str | None] | None = None) -> tuple[bool, Any]:
        """Run one stage call under the fault policy: ``(ok, value)``."""
        try:
            value = fn()
        except SmapkitError:
            raise  # a user error (bad config or data), not a keyframe's fault: one line, exit 2
        except Exception as exc:
            self.faults.failed(group, f"raised {type(exc).__name__}: {exc}", exc, **where)
            return False, None
        problem = check(value) if check is not None else None
        if problem:
            self.faults.failed(group, problem, **where)
            return False, None
        self.faults.succeeded(group)
        return True, value

    def _track(self, frame) -> TrackingResult | None:
        where = {"frame_index": frame.index, "timestamp_ns": frame.timestamp_ns}
        self.result.frames_read += 1
        with self.timer.time("tracking"):
            ok, res = self._call("tracker", lambda: self.tracker.track(frame), where,
                                 lambda r: None if is_rigid(r.world_T_cam) else "returned a non-rigid pose")
        if not ok:
            return None
        self.result.timestamps_ns.append(res.timestamp_ns)
        self.result.world_T_cam.append(np.asarray(res.world_T_cam, np.float64))
        self.result.tracking_ok.append(bool(res.ok))
        if res.keyframe is not None:
            self.result.keyframes_total += 1
        for ob in self.observers:
            ob.on_tracked(res)
        return res

    def _keyframe_item(self, keyframe: Keyframe):
        """What goes down the queues for a new keyframe: its id, or a restored keyframe."""
        prediction = self.restored.get(keyframe.timestamp_ns)
        if prediction is None:
            return keyframe.keyframe_id
        return MappedKeyframe(keyframe, (), None, None, prediction, restored=True)

    def _dense_depth(self, item) -> MappedKeyframe | None:
        if isinstance(item, MappedKeyframe):   # restored from a checkpoint: no MVS
            return item
        keyframe_id = item
        history = getattr(self.selector, "history", None)
        if history is not None:  # later references are newer: older keyframes are no source
            self.keyframe_map.release_before(keyframe_id, history)
        ref = self.keyframe_map.get(keyframe_id)
        where = {"keyframe_id": keyframe_id, "frame_index": ref.frame_index, "timestamp_ns": ref.timestamp_ns}
        shape = (ref.camera.height, ref.camera.width)
        with self.timer.time("selection"):
            ok, window = self._call("keyframes", lambda: self.selector.select(self.keyframe_map, keyframe_id),
                                    where, lambda w: _released_sources(w, history))
        if not ok or window is None:
            return None
        ref = window.reference
        sparse = sparse_depth_map(ref.observations, ref.camera, self.sparse_max_depth,
                                  self.sparse_max_reproj_error)
        with self.timer.time("completion"):
            ok, prior = self._call("completer", lambda: self.completer.complete(ref.image, sparse, ref.camera),
                                   where, lambda p: _depth_problem(p.depth, shape))
        if not ok:
            return None
        with self.timer.time("mvs"):
            ok, prediction = self._call("mvs", lambda: self.mvs.predict(window, prior), where,
                                        lambda p: _depth_problem(p.depth, shape))
        if not ok:
            return None
        for ob in self.observers:
            ob.on_depth(ref, prediction)
        return MappedKeyframe(ref, tuple(s.keyframe_id for s in window.sources), sparse, prior, prediction)

    def _fuse(self, mapped: MappedKeyframe) -> None:
        kf = mapped.keyframe
        world_T_cam = self.keyframe_map.get(kf.keyframe_id).world_T_cam  # latest (refined) pose
        where = {"keyframe_id": kf.keyframe_id, "frame_index": kf.frame_index, "timestamp_ns": kf.timestamp_ns}
        if not is_rigid(world_T_cam):
            self.faults.failed("tracker", "keyframe pose is not rigid", **where)
            return
        if not (mapped.restored and self.fuser_loaded):
            with self.timer.time("fusion"):
                ok, _ = self._call("fuser", lambda: self.fuser.integrate(mapped.prediction.depth, kf.image,
                                                                         kf.camera, world_T_cam,
                                                                         confidence=mapped.prediction.confidence), where)
            if not ok:
                return
        mapped = replace(mapped, keyframe=replace(kf, image=None), sparse_depth=None, prior=None,
                         prediction=replace(mapped.prediction, confidence=None))  # what outputs need
        self.result.mapped.append(mapped)
        self._fusions += 1
        if self.on_keyframe is not None:
            self.on_keyframe(mapped)
        if self.checkpoint_every and self.on_checkpoint is not None and not mapped.restored \
                and len(self.result.mapped) % self.checkpoint_every == 0:
            with self.timer.time("checkpoint"):
                self.on_checkpoint(self.result)
        if self.observers and self.mesh_every > 0 and self._fusions % self.mesh_every == 0:
            with self.timer.time("meshing"):
                ok, mesh = self._call("fuser", self.fuser.extract_mesh, where)
            if ok:
                for ob in self.observers:
                    ob.on_mesh(mesh)

    # --- stops -----------------------------------------------------------------------
    def _halted(self) -> bool:
        """Drop what is queued: an error, a second stop request, or the grace time is over."""
        if self._stop.is_set():
            return True
        if self.stop.stop_now:
            self._notice()
            self._stop.set()
            return True
        if self.stop.first_at is not None and time.monotonic() - self.stop.first_at > self.grace_s:
            log.warning("the grace time of %.0f s after %s is over: dropping the queued keyframes",
                        self.grace_s, self.stop.reason)
            self._stop.set()
            return True
        return False

    def _notice(self) -> None:
        """Log each stop request once, from a pipeline thread (not the signal handler)."""
        if self.stop.count > self._noticed:
            if self._noticed == 0:
                self.result.interrupted, self.result.stop_reason = True, self.stop.reason
                log.warning("%s: no more frames; mapping the queued keyframes (at most %.0f s; send "
                            "it again to stop now)", self.stop.reason, self.grace_s)
            if self.stop.count >= 2:
                log.warning("stop requested again: dropping the queued keyframes")
            self._noticed = self.stop.count

    def _keyboard_interrupt(self) -> None:
        self.stop.request("SIGINT")
        self._notice()

    # --- drivers ---------------------------------------------------------------------
    def _frames(self):
        for i, frame in enumerate(self.dataset):
            if self.stop.stop_reading:
                self._notice()
                return
            if self._stop.is_set() or (self.max_frames is not None and i >= self.max_frames):
                return
            yield frame

    def run(self) -> RunResult:
        """Process the whole dataset; returns :attr:`result`.

        Raises the error that ended the run early (a :class:`StageError` or any other
        exception) after every thread has stopped and the mesh of what was fused is built;
        :attr:`result` then holds what was made so far.
        """
        self.tracker.start(self.dataset.rig, self.keyframe_map)
        t0 = time.perf_counter()
        try:
            try:
                if self.parallel:
                    self._run_parallel()
                else:
                    self._run_sequential()
            except KeyboardInterrupt:
                self._keyboard_interrupt()
                log.warning("interrupted: stopping and writing what was mapped so far")
            finally:
                self.tracker.finish()
        except BaseException as exc:
            self.result.error = exc
        self._notice()
        self._finish(t0)
        if self.result.error is not None:
            raise self.result.error
        return self.result

    def _finish(self, t0: float) -> None:
        with self.timer.time("meshing"):
            try:
                self.result.mesh = canonical_mesh(self.fuser.extract_mesh())
            except Exception as exc:
                log.error("%s could not extract the final mesh: %s: %s", self.names["fuser"],
                          type(exc).__name__, exc)
                if self.result.error is None:
                    self.result.error = exc
        self.result.wall_s = time.perf_counter() - t0
        self.result.timings_ms = self.timer.mean_ms()
        self.result.faults = self.faults.summary()
        self.result.faults["failed_frames"] = self.faults.counts.get("tracker", 0)
        self.result.backlog = {"policy": self.backlog_policy,
                               **{k: (round(v, 3) if isinstance(v, float) else v) for k, v in self._backlog.items()}}
        self.result.peak_rss_mb = round(peak_rss_mb(), 1)

    def _run_sequential(self) -> None:
        for frame in self._frames():
            res = self._track(frame)
            if res is None or res.keyframe is None:
                continue
            mapped = self._dense_depth(self._keyframe_item(res.keyframe))
            if mapped is not None:
                self._fuse(mapped)

    def _worker(self, name: str, inbox: queue.Queue, step, outbox: queue.Queue | None) -> threading.Thread:
        def loop():
            try:
                while True:
                    item = inbox.get()
                    if item is _DONE:
                        break
                    self._busy[name] = True  # set before the halt check (see _close)
                    try:
                        # what was predicted is always fused (fast); the depth stage drops its
                        # queue on an error, a second stop request or the end of the grace time
                        if name != "fusion" and (self._halted() or self._failed.is_set()):
                            self._backlog["dropped_on_stop"] += 1
                            continue  # drain so the producer never blocks
                        out = step(item)
                    finally:
                        self._busy[name] = False
                    if outbox is not None and out is not None:
                        self._put(outbox, out)
            except BaseException as exc:  # surfaced in the main thread
                self._errors.append(exc)
                self._failed.set()
                while inbox.get() is not _DONE:
                    pass
            finally:
                if outbox is not None:
                    outbox.put(_DONE)
        thread = threading.Thread(target=loop, name=f"smapkit-{name}", daemon=True)
        thread.start()
        return thread

    def _put(self, q: queue.Queue, item, drop_oldest: bool = False) -> None:
        """Put ``item``; a full queue waits (counted) or, with ``drop_oldest``, loses its head."""
        waited = None
        while True:
            try:
                q.put_nowait(item)
                break
            except queue.Full:
                pass
            if drop_oldest:
                try:
                    old = q.get_nowait()
                except queue.Empty:
                    continue
                if isinstance(old, MappedKeyframe):  # restored from a checkpoint: never dropped
                    q.put(old)
                    drop_oldest = False
                    continue
                self._backlog["dropped_keyframes"] += 1
                (log.warning if self._backlog["dropped_keyframes"] == 1 else log.debug)(
                    "backlog: mapping falls behind; dropped queued keyframe %s (pipeline.backlog="
                    "drop_oldest; metrics.json counts the drops)", old)
                continue
            if waited is None:
                waited = time.perf_counter()
                self._backlog["waits"] += 1
            if self._halted():
                break
            try:
                q.put(item, timeout=0.1)
                break
            except queue.Full:
                continue
        if waited is not None:
            self._backlog["wait_s"] += time.perf_counter() - waited

    def _run_parallel(self) -> None:
        to_depth: queue.Queue = queue.Queue(self.queue_size)
        to_fusion: queue.Queue = queue.Queue(self.queue_size)
        threads = [self._worker("depth", to_depth, self._dense_depth, to_fusion),
                   self._worker("fusion", to_fusion, self._fuse, None)]
        try:
            try:
                for frame in self._frames():
                    if self._stop.is_set() or self._failed.is_set():
                        break
                    res = self._track(frame)
                    if res is None or res.keyframe is None:
                        continue
                    item = self._keyframe_item(res.keyframe)
                    drop = self.backlog_policy == "drop_oldest" and not isinstance(item, MappedKeyframe)
                    self._put(to_depth, item, drop_oldest=drop)
                    self._backlog["max_depth_queue"] = max(self._backlog["max_depth_queue"], to_depth.qsize())
            except KeyboardInterrupt:
                self._keyboard_interrupt()
        except BaseException:
            self._failed.set()
            raise
        finally:
            self._close(to_depth, threads)
        if self._errors:
            raise self._errors[0]

    def _close(self, first: queue.Queue, threads: list[threading.Thread]) -> None:
        """Send the end marker down the queues and wait for the workers; a second stop request
        (or Ctrl-C) while waiting, or the end of the grace time, makes them drop what is left."""
        delivered = False
        while not delivered or any(t.is_alive() for t in threads):
            try:
                self._notice()
                self._halted()
                if not delivered:
                    try:
                        first.put(_DONE, timeout=0.2)  # the workers drain, so this goes in
                        delivered = True
                    except queue.Full:
                        pass
                if self._abandon(first):
                    return
                for thread in threads:
                    thread.join(timeout=0.2)
            except KeyboardInterrupt:
                self._keyboard_interrupt()

    def _abandon(self, first: queue.Queue) -> bool:
        """After a stop request whose grace time is over (or a second one), do not wait for a
        keyframe still in selection, completion or MVS: once fusion is idle the outputs can
        be written. The depth thread ends by itself when its call returns (with the process,
        from the CLI); the keyframe is counted as ``abandoned_in_progress``."""
        if not (self.stop.count and self._stop.is_set() and self._busy.get("depth")
                and not self._busy.get("fusion")):
            return False
        while True:  # make room for the end marker, so both threads can end later
            try:
                first.get_nowait()
                self._backlog["dropped_on_stop"] += 1
            except queue.Empty:
                break
        first.put(_DONE)
        self._backlog["abandoned_in_progress"] = 1
        log.warning("stopping without waiting for the keyframe in %s / %s (it ends with the process)",
                    self.names["completer"], self.names["mvs"])
        return True
