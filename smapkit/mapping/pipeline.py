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
- Playback (``playback_rate``): 0 reads the frames as fast as tracking takes them (offline);
  ``R > 0`` hands frame ``i`` over no earlier than ``(t_i - t_0) / R`` seconds after the first,
  as a live camera would at ``R = 1``. A frame is then captured at that time (frame-to-map
  latency counts from it, so it includes the time tracking falls behind); no frame is skipped,
  and the lag behind the camera is counted (``RunResult.playback``).
- Reading ahead (``read_ahead``): with N > 0 the frames are read in a thread of their own, at
  most N in front of tracking (:mod:`.read_ahead`); the same frames in the same order, and a
  dataset's error is raised at the frame where it happened.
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
- Ground truth: no stage sees it; only a tracker declaring ``reads_ground_truth`` gets the
  frames' ``gt_*`` (see :mod:`smapkit.mapping.steps`). The scorer needs the depth maps of
  keyframes only, so unless the tracker reads ground truth the frames are read without theirs
  (``Dataset.iter_frames(gt_depth=False)``) and a keyframe's is read when it is made
  (``Dataset.gt_depth_at``); the default sequence's 300 depth PNGs cost 1.6 CPU s to decode.

Layout: the result types are in :mod:`smapkit.mapping.results`, the stage steps in
:mod:`smapkit.mapping.steps`, the policies and checks in :mod:`smapkit.mapping.policy`; this
module schedules the steps (threads, queues, backlog, stops) and re-exports the public names.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Callable

from smapkit.core.capabilities import declared, handed_to
from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import Dataset, DepthCompleter, Fuser, KeyframeSelector, MVSNet, Tracker
from smapkit.core.os_threads import name_this_thread
from smapkit.core.types import DepthPrediction
from smapkit.mapping.depth_pool import DepthPool
from smapkit.mapping.read_ahead import ReadAhead
from smapkit.mapping.mesher import BackgroundMesher
from smapkit.mapping.policy import StopRequest, canonical_mesh, peak_rss_mb
from smapkit.mapping.final_poses import RefusionSettings, correct_trajectory, refuse_run
from smapkit.mapping.results import MappedKeyframe, Observer, RunResult
from smapkit.mapping.steps import StageSteps

log = logging.getLogger(__name__)

_DONE = object()
LATE_S = 0.05   # with playback_rate: a frame handed over more than this after its capture is late


class Pipeline(StageSteps):
    """Runs one dataset through the five stages.

    Args:
        parallel: threads and bounded queues (True) or the deterministic inline order.
        queue_size: bound of each inter-stage queue.
        sparse_max_depth, sparse_max_reproj_error: the paper's sparse-depth filter (5 m, 2 px).
        mesh_every: extract a mesh for observers every N fusions (0 = never during the run).
        mesh_every_s: also every S seconds while the map changes (0 = off).
        mesh_in_background: in parallel mode, observers' meshes come from a low-priority
            thread when the fuser has ``live_mesh`` (:mod:`smapkit.mapping.mesher`); False:
            the fusion thread calls ``extract_mesh``, as before.
        mesh_nice: niceness added to that thread (Linux).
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
        depth_workers: depth-stage threads in parallel mode (:mod:`smapkit.mapping.depth_pool`);
            more than one only when the completer and the MVS declare ``concurrent``.
        playback_rate: 0 (as fast as tracking goes) or the rate of the simulated live camera
            relative to the timestamps (see the module docstring).
        read_ahead: frames read in a thread of their own ahead of tracking (0: read inline).
    """

    def __init__(self, dataset: Dataset, tracker: Tracker, selector: KeyframeSelector,
                 completer: DepthCompleter, mvs: MVSNet, fuser: Fuser, *, parallel: bool = True,
                 queue_size: int = 4, sparse_max_depth: float = 5.0,
                 sparse_max_reproj_error: float = 2.0, mesh_every: int = 5, mesh_every_s: float = 0.0,
                 mesh_in_background: bool = True, mesh_nice: int = 10, max_frames: int | None = None, observers: list[Observer] = (),
                 on_keyframe: Callable[[MappedKeyframe], None] | None = None,
                 on_stage_error: str = "skip", max_consecutive_failures: int = 10,
                 backlog: str = "wait", grace_s: float = float("inf"), stop: StopRequest | None = None,
                 names: dict[str, str] | None = None, checkpoint_every: int = 0,
                 on_checkpoint: Callable[[RunResult], None] | None = None,
                 restored: dict[int, DepthPrediction] | None = None, fuser_loaded: bool = False,
                 depth_workers: int = 1, playback_rate: float = 0.0, read_ahead: int = 0,
                 refusion: RefusionSettings | None = None, final_trajectory: bool = False) -> None:
        if backlog not in ("wait", "drop_oldest"):
            raise ValueError(f"backlog must be 'wait' or 'drop_oldest', got {backlog!r}")
        if not playback_rate >= 0:
            raise SmapkitError(f"pipeline.playback_rate must be 0 (as fast as tracking goes) or above "
                               f"(1.0: the camera's rate), got {playback_rate!r}")
        super().__init__(tracker, selector, completer, mvs, fuser, sparse_max_depth=sparse_max_depth,
                         sparse_max_reproj_error=sparse_max_reproj_error, mesh_every=mesh_every,
                         mesh_every_s=mesh_every_s, mesh_in_background=mesh_in_background,
                         observers=observers, on_keyframe=on_keyframe, on_stage_error=on_stage_error,
                         max_consecutive_failures=max_consecutive_failures, names=names,
                         checkpoint_every=checkpoint_every, on_checkpoint=on_checkpoint,
                         restored=restored, fuser_loaded=fuser_loaded, refuse_moved=refusion is not None)
        self.refusion = refusion
        self.final_trajectory = bool(final_trajectory)
        if refusion is not None and not self.refuse_moved:
            log.warning("pipeline.refuse_moved: %s cannot empty its map (no reset()): keyframes stay where "
                        "they were fused", self.names["fuser"])
        self.dataset = dataset
        # frames without their depth maps, a keyframe's read on demand, unless the tracker is an
        # oracle that reads every frame's (Dataset.iter_frames, Dataset.gt_depth_at)
        # (a duck-typed dataset without them is iterated as it is)
        deferrable = hasattr(dataset, "iter_frames") and hasattr(dataset, "gt_depth_at")
        if deferrable and not declared(tracker, Tracker, "reads_ground_truth"):
            self.gt_depth_at = dataset.gt_depth_at
        self.mesh_nice = int(mesh_nice)
        self.parallel, self.queue_size = parallel, max(1, queue_size)
        self.depth_workers = self._usable_depth_workers(int(depth_workers))
        self.max_frames = max_frames
        self.playback_rate = float(playback_rate)
        if int(read_ahead) < 0:
            raise SmapkitError(f"pipeline.read_ahead must be 0 (read inline) or more frames, got {read_ahead!r}")
        self.read_ahead = int(read_ahead)
        self._lags_s: list[float] = []       # per frame handed over, with playback_rate
        self.backlog_policy, self.grace_s = backlog, float(grace_s)
        self.stop = stop if stop is not None else StopRequest()
        self._stop = threading.Event()       # drop whatever is queued (second request, grace over)
        self._failed = threading.Event()     # a stage raised: read no more frames, map nothing new,
                                             # but fuse what is already predicted
        self._errors: list[BaseException] = []
        self._backlog = {"waits": 0, "wait_s": 0.0, "dropped_keyframes": 0, "dropped_on_stop": 0,
                         "max_depth_queue": 0, "abandoned_in_progress": 0}
        self._noticed = 0                    # stop requests already logged
        self._busy: dict[str, bool] = {}     # worker name -> inside a step

    def _usable_depth_workers(self, wanted: int) -> int:
        if wanted < 1:
            raise ValueError(f"depth_workers must be >= 1, got {wanted}")
        if wanted == 1:
            return 1
        serial = [self.names[g] for g, stage, interface in (("completer", self.completer, DepthCompleter),
                                                            ("mvs", self.mvs, MVSNet))
                  if not declared(stage, interface, "concurrent")]
        if serial:
            log.warning("pipeline.depth_workers=%d: %s do(es) not declare concurrent calls safe; using one "
                        "depth worker", wanted, " and ".join(serial))
            return 1
        return wanted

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
        frames = self.dataset if self.gt_depth_at is None else self.dataset.iter_frames(gt_depth=False)
        reader = ReadAhead(frames, self.read_ahead) if self.read_ahead > 0 else None
        try:
            yield from self._handed_frames(frames if reader is None else reader)
        finally:
            if reader is not None:
                reader.close()

    def _handed_frames(self, frames):
        start = None          # (wall clock, timestamp) of the first frame, with playback_rate
        for i, frame in enumerate(frames):
            if self.stop.stop_reading:
                self._notice()
                return
            if self._stop.is_set() or (self.max_frames is not None and i >= self.max_frames):
                return
            captured = time.perf_counter()
            if self.playback_rate > 0:
                start = start or (captured, frame.timestamp_ns)
                captured = start[0] + (frame.timestamp_ns - start[1]) * 1e-9 / self.playback_rate
                if not self._wait_until(captured):
                    return
                self._lags_s.append(time.perf_counter() - captured)
            self._read_at.append((frame.index, captured))  # frame-to-map latency
            yield frame

    def _sent_ahead(self, frames):
        """``frames``, each sent to a tracker that takes frames ahead (``send_ahead``: the
        tracker in its own process) before it is handed on, and the one after it too, so the
        tracker has its next frame while this one's result is handled."""
        send = getattr(self.tracker, "send_ahead", None)
        if send is None:
            yield from frames
            return
        frames = iter(frames)
        try:
            frame = next(frames, None)
            if frame is not None:
                send(handed_to(self.tracker, frame))
            while frame is not None:
                after = None if self._stop.is_set() or self._failed.is_set() else next(frames, None)
                if after is not None:
                    send(handed_to(self.tracker, after))
                yield frame
                frame = after
        finally:
            if hasattr(frames, "close"):
                frames.close()   # a reader thread stops at once

    def _wait_until(self, due: float) -> bool:
        """Sleep until ``due`` (perf_counter seconds) in short steps; False when a stop came."""
        while (left := due - time.perf_counter()) > 0:
            time.sleep(min(left, 0.05))
            if self.stop.stop_reading or self._stop.is_set():
                self._notice()
                return False
        return True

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
        self.fuse_settled(everything=True)   # keyframes still provisional: at their poses now
        if self.meshes_for_observers:
            made = list(self.timer.records.get("meshing", ()))
            self.result.observer_meshes = {
                "where": "background" if self.mesher is not None else "inline", "meshes": len(made),
                "mean_ms": round(float(sum(made) / len(made)), 3) if made else None}
            if self.mesher is not None:
                self.result.observer_meshes.update(requests=self.mesher.requests, unchanged=self.mesher.unchanged)
        if self.final_trajectory:
            keyframes = [(k.timestamp_ns, k.world_T_cam) for k in map(self.keyframe_map.get, self.keyframe_map.ids())]
            self.result.frames_corrected = correct_trajectory(self.result.timestamps_ns, self.result.world_T_cam,
                                                              self.result.tracking_ok, keyframes)
        if self.refuse_moved and self.result.error is None:
            self._refuse()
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
        if self._lags_s:   # with playback_rate: how far behind the simulated camera frames were handed over
            lags = self._lags_s
            self.result.playback = {"rate": self.playback_rate, "frames": len(lags),
                                    "frames_late": sum(lag > LATE_S for lag in lags),
                                    "mean_lag_s": round(sum(lags) / len(lags), 4), "max_lag_s": round(max(lags), 4)}

    def _refuse(self) -> None:
        """Every mapped keyframe fused again at its final pose if any moved (:mod:`.final_poses`)."""
        with self.timer.time("refusion"):
            error = refuse_run(self.result, self.fuser, self.keyframe_map, self.refusion, self.names["fuser"])
        if error is not None:
            self.result.error = error

    def _run_sequential(self) -> None:
        def map_keyframes(keyframes):
            for keyframe in keyframes:
                mapped = self._dense_depth(self._keyframe_item(keyframe))
                if mapped is not None:
                    self._fuse(mapped)

        for frame in self._frames():
            res = self._track(frame)
            map_keyframes([] if res is None else res.keyframes())
        if not (self._stop.is_set() or self._failed.is_set()):
            map_keyframes(self._flush())

    def _worker(self, name: str, inbox: queue.Queue, step, outbox: queue.Queue | None) -> threading.Thread:
        def loop():
            name_this_thread(f"smapkit-{name}")
            try:
                while True:
                    item = inbox.get()
                    if item is _DONE:
                        break
                    self._busy[name] = True  # set before the halt check (see _close)
                    try:
                        # what was predicted is always fused (fast); the depth stage drops its
                        # queue on an error, a second stop request or the end of the grace time
                        if name != "fusion" and self._skip_depth(item):
                            continue  # drain so the producer never blocks
                        out = step(item)
                    finally:
                        self._busy[name] = False
                    if outbox is not None and out is not None:
                        self._put(outbox, out)
            except BaseException as exc:  # surfaced in the main thread
                self._worker_failed(exc)
                while inbox.get() is not _DONE:
                    pass
            finally:
                if outbox is not None:
                    outbox.put(_DONE)
        thread = threading.Thread(target=loop, name=f"smapkit-{name}", daemon=True)
        thread.start()
        return thread

    def _skip_depth(self, item) -> bool:
        """A depth worker drops its queue on an error, a second stop request or the end of
        the grace time (counted, the scorer's truth forgotten)."""
        if self._halted() or self._failed.is_set():
            self._backlog["dropped_on_stop"] += 1
            self._forget(item)
            return True
        return False

    def _worker_failed(self, exc: BaseException) -> None:
        self._errors.append(exc)
        self._failed.set()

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
                self._forget(old)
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
        if self.depth_workers == 1:
            threads = [self._worker("depth", to_depth, self._dense_depth, to_fusion)]
        else:
            threads = DepthPool(self.depth_workers, to_depth, to_fusion, _DONE, select=self._select,
                                predict=self._predict, skip=self._skip_depth, put=self._put,
                                on_error=self._worker_failed, busy=self._busy).threads
        threads.append(self._worker("fusion", to_fusion, self._fuse, None))
        if self.meshes_for_observers and self.live_mesh is not None:
            self.mesher = BackgroundMesher(self.live_mesh, self._deliver_mesh, self._mesher_failed,
                                           self._mesher_crashed, self.mesh_every_s, self.mesh_nice,
                                           self.timer).start()

        def queue_keyframes(keyframes):
            for keyframe in keyframes:
                item = self._keyframe_item(keyframe)
                drop = self.backlog_policy == "drop_oldest" and not isinstance(item, MappedKeyframe)
                self._put(to_depth, item, drop_oldest=drop)
                self._backlog["max_depth_queue"] = max(self._backlog["max_depth_queue"], to_depth.qsize())

        try:
            try:
                for frame in self._sent_ahead(self._frames()):
                    if self._stop.is_set() or self._failed.is_set():
                        break
                    res = self._track(frame)
                    queue_keyframes([] if res is None else res.keyframes())
                if not (self._stop.is_set() or self._failed.is_set()):
                    queue_keyframes(self._flush())
            except KeyboardInterrupt:
                self._keyboard_interrupt()
        except BaseException:
            self._failed.set()
            raise
        finally:
            self._close(to_depth, threads)
            if self.mesher is not None:
                self.mesher.stop()   # after the extraction in progress, if any
        if self._errors:
            raise self._errors[0]

    def _mesher_failed(self, exc: BaseException) -> None:
        """``live_mesh`` raised: a fuser failure under the fault policy (a user error, or the
        policy's stop, ends the run as from the fusion thread)."""
        if isinstance(exc, SmapkitError):
            raise exc
        self.faults.failed("fuser", f"live_mesh raised {type(exc).__name__}: {exc}", exc)

    def _mesher_crashed(self, exc: BaseException) -> None:
        self._errors.append(exc)
        self._failed.set()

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
        depth_busy = any(busy for name, busy in self._busy.items() if name.startswith("depth"))
        if not (self.stop.count and self._stop.is_set() and depth_busy and not self._busy.get("fusion")):
            return False
        while True:  # make room for the end marker, so both threads can end later
            try:
                self._forget(first.get_nowait())
                self._backlog["dropped_on_stop"] += 1
            except queue.Empty:
                break
        first.put(_DONE)
        self._backlog["abandoned_in_progress"] = 1
        log.warning("stopping without waiting for the keyframe in %s / %s (it ends with the process)",
                    self.names["completer"], self.names["mvs"])
        return True
