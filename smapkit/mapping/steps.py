"""The steps of a mapping run, each stage call under the fault policy: tracking one frame,
the dense depth of one keyframe (selection, sparse depth, completion, MVS), fusing it.

:class:`~smapkit.mapping.pipeline.Pipeline` schedules these steps (inline or on threads);
they hold no scheduling logic themselves.

Ground truth never reaches a plugin (docs/architecture.md, "Ground truth"): a frame goes to
the tracker without ``gt_*`` unless the tracker declares ``reads_ground_truth``
(:func:`~smapkit.core.capabilities.handed_to`); the keyframe map stores keyframes without
them, so the selector, completer, MVS and fuser never see them even when an oracle tracker
made the keyframe; tracking results reach observers without them. The scorer's copy is
taken here from the dataset's frame that became the keyframe, carried to the keyframe's
:class:`~smapkit.mapping.results.MappedKeyframe` (``gt_world_T_cam``, ``gt_depth``).
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from smapkit.core.capabilities import FlushingTracker, LiveMeshing, ResettableFuser, declared, handed_to
from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import sparse_depth_map
from smapkit.core.interfaces import (DepthCompleter, Fuser, KeyframeMap, KeyframeSelector, MVSNet,
                                     Tracker)
from smapkit.core.types import (DepthPrediction, Frame, Keyframe, KeyframeWindow, TrackingResult,
                                without_ground_truth)
from smapkit.mapping.final_poses import RefusionSettings, bounded_window_scale
from smapkit.mapping.policy import FaultPolicy, _depth_problem, _released_sources, is_rigid
from smapkit.mapping.results import MappedKeyframe, Observer, RunResult, StageTimer

_QUEUED = object()   # _integrate: look the keyframe's queue entry up

#: frames whose ground truth is remembered for a keyframe made from an earlier frame than the
#: one just tracked (both built-in trackers make keyframes of the current frame)
TRUTH_LOOKBACK = 8


@dataclass(frozen=True)
class _Selected:
    """A keyframe between selection and completion: its window, sparse depth (HxW), the fault
    policy's ``where`` and the scorer's ground truth."""

    window: KeyframeWindow
    sparse: np.ndarray
    where: dict
    gt_pose: np.ndarray | None
    gt_depth: np.ndarray | None


class StageSteps:
    """The stages of a run and the steps that call them; see the module docstring.

    The arguments are :class:`~smapkit.mapping.pipeline.Pipeline`'s of the same names.
    """

    def __init__(self, tracker: Tracker, selector: KeyframeSelector, completer: DepthCompleter,
                 mvs: MVSNet, fuser: Fuser, *, sparse_max_depth: float, sparse_max_reproj_error: float,
                 mesh_every: int, mesh_every_s: float, mesh_in_background: bool, observers: list[Observer],
                 on_keyframe: Callable[[MappedKeyframe], None] | None, on_stage_error: str,
                 max_consecutive_failures: int, names: dict[str, str] | None, checkpoint_every: int,
                 on_checkpoint: Callable[[RunResult], None] | None,
                 restored: dict[int, DepthPrediction] | None, fuser_loaded: bool, refuse_moved: bool) -> None:
        self.tracker, self.selector = tracker, selector
        self.refuse_moved = bool(refuse_moved) and isinstance(fuser, ResettableFuser)
        self.completer, self.mvs, self.fuser = completer, mvs, fuser
        self.sparse_max_depth, self.sparse_max_reproj_error = sparse_max_depth, sparse_max_reproj_error
        self.mesh_every, self.mesh_every_s = int(mesh_every), max(0.0, float(mesh_every_s))
        self.observers = list(observers)
        # the observers' meshes (smapkit.mapping.mesher): the fuser's live_mesh when it has one
        # and mesh_in_background; the pipeline's background mesher when it runs one
        self.live_mesh = fuser.live_mesh if mesh_in_background and isinstance(fuser, LiveMeshing) else None
        self.mesher = None
        self._last_mesh_at = time.monotonic()
        self.on_keyframe = on_keyframe
        stages = {"tracker": tracker, "keyframes": selector, "completer": completer, "mvs": mvs,
                  "fuser": fuser}
        self.names = {g: (names or {}).get(g, type(s).__name__) for g, s in stages.items()}
        self.faults = FaultPolicy(on_stage_error, max_consecutive_failures, self.names)
        self.checkpoint_every, self.on_checkpoint = max(0, int(checkpoint_every)), on_checkpoint
        self.restored = dict(restored or {})
        self.fuser_loaded = fuser_loaded
        self.keyframe_map = KeyframeMap(keep_ground_truth=False)
        self.timer = StageTimer()
        self.result = RunResult()
        self._fusions = 0
        # the scorer's ground truth: of the last frames read, and per keyframe until it is mapped
        self._recent_truth: deque[tuple[int, int, np.ndarray | None, np.ndarray | None]] = \
            deque(maxlen=TRUTH_LOOKBACK + max(0, int(declared(tracker, Tracker, "recovers_frames"))))
        self._row_of_frame: dict[int, int] = {}   # frame index -> its row in the trajectory
        self._truth: dict[int, tuple[np.ndarray | None, np.ndarray | None]] = {}
        # set by the pipeline when the frames come without their depth maps: reads a
        # keyframe's on demand (Dataset.gt_depth_at)
        self.gt_depth_at: Callable[[int], np.ndarray | None] | None = None
        # frame-to-map latency: when the last frames were read (the pipeline's frame iterator
        # adds them; as far back as a recovered keyframe may reach), and for each keyframe sent
        # to the depth stage, in order, its frame's time
        self._read_at: deque[tuple[int, float]] = deque(maxlen=self._recent_truth.maxlen)
        self._tracking_index: int | None = None
        self._queued_at: deque[tuple[int, float | None, bool]] = deque()
        # predicted keyframes waiting for the tracker to settle their poses, with their queue entry
        self._held: list[tuple[MappedKeyframe, tuple[float | None, bool] | None]] = []
        self._held_lock = threading.Lock()
        self._predicted_provisional: set[int] = set()   # keyframe ids whose window had a provisional pose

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

    # --- ground truth: the scorer's copy ------------------------------------------------
    def _remember_truth(self, frame: Frame) -> None:
        if frame.gt_world_T_cam is not None or frame.gt_depth is not None or self.gt_depth_at is not None:
            pose = None if frame.gt_world_T_cam is None else np.array(frame.gt_world_T_cam, np.float64)
            self._recent_truth.append((frame.index, frame.timestamp_ns, pose, frame.gt_depth))

    def _truth_of(self, keyframe: Keyframe) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The scorer's ``(gt_world_T_cam, gt_depth)`` of a keyframe's frame (a depth map the
        frames came without is read now)."""
        for index, timestamp_ns, pose, depth in reversed(self._recent_truth):
            if index == keyframe.frame_index:
                if depth is None and self.gt_depth_at is not None:
                    depth = self.gt_depth_at(timestamp_ns)
                return pose, depth
        return None, None

    def _forget(self, item) -> None:
        """A queued keyframe (its id) that will not be mapped: drop the scorer's copy of its truth."""
        if not isinstance(item, MappedKeyframe):
            self._truth.pop(item, None)

    # --- the three steps -------------------------------------------------------------
    def _track(self, frame: Frame) -> TrackingResult | None:
        where = {"frame_index": frame.index, "timestamp_ns": frame.timestamp_ns}
        self._tracking_index = frame.index   # the frame whose result is handled now
        self.result.frames_read += 1
        self._remember_truth(frame)
        handed = handed_to(self.tracker, frame)
        with self.timer.time("tracking"):
            ok, res = self._call("tracker", lambda: self.tracker.track(handed), where,
                                 lambda r: None if is_rigid(r.world_T_cam) else "returned a non-rigid pose")
        if not ok:
            return None
        for keyframe in res.keyframes():
            self._truth[keyframe.keyframe_id] = self._truth_of(keyframe)
        res = without_ground_truth(res)
        self._apply_recovered(res.recovered)
        self._row_of_frame[res.frame_index] = len(self.result.timestamps_ns)
        if len(self._row_of_frame) > self._recent_truth.maxlen:
            del self._row_of_frame[next(iter(self._row_of_frame))]
        self.result.timestamps_ns.append(res.timestamp_ns)
        self.result.world_T_cam.append(np.asarray(res.world_T_cam, np.float64))
        self.result.tracking_ok.append(bool(res.ok))
        self.result.keyframes_total += len(res.keyframes())
        for ob in self.observers:
            ob.on_tracked(res)
        return res

    def _apply_recovered(self, recovered) -> None:
        """Frames posed only now: their rows are replaced (beyond the reach: counted, ignored)."""
        for earlier in recovered:
            row = self._row_of_frame.get(earlier.frame_index)
            if row is None or not is_rigid(earlier.world_T_cam):
                self.result.recovered_ignored += 1
                continue
            self.result.world_T_cam[row] = np.asarray(earlier.world_T_cam, np.float64)
            self.result.tracking_ok[row] = bool(earlier.ok)
            self.result.recovered_frames += 1

    def _flush(self) -> list[Keyframe]:
        """After the last frame: a :class:`FlushingTracker`'s held-back results are applied
        like ``recovered``; returns their keyframes, to be mapped."""
        if not isinstance(self.tracker, FlushingTracker):
            return []
        ok, results = self._call("tracker", lambda: tuple(self.tracker.flush()), {"frame_index": None})
        if not ok or not results:
            return []
        keyframes = [r.keyframe for r in results if r.keyframe is not None]
        for keyframe in keyframes:
            self._truth[keyframe.keyframe_id] = self._truth_of(keyframe)
        results = [without_ground_truth(r) for r in results]
        self._apply_recovered(results)
        self.result.keyframes_total += len(keyframes)
        return [r.keyframe for r in results if r.keyframe is not None]

    def _keyframe_item(self, keyframe: Keyframe):
        """What goes down the queues for a new keyframe: its id, or a restored keyframe."""
        prediction = self.restored.get(keyframe.timestamp_ns)
        if prediction is None:
            read_at = next((t for index, t in reversed(self._read_at) if index == keyframe.frame_index), None)
            late = self._tracking_index != keyframe.frame_index   # recovered, flushed
            self._queued_at.append((keyframe.keyframe_id, read_at, late))
            return keyframe.keyframe_id
        gt_pose, gt_depth = self._truth.pop(keyframe.keyframe_id, (None, None))
        return MappedKeyframe(keyframe, (), None, None, prediction, restored=True,
                              gt_world_T_cam=gt_pose, gt_depth=gt_depth)

    def _dense_depth(self, item) -> MappedKeyframe | None:
        """Selection, sparse depth, completion and MVS of one queued keyframe (or a restored one)."""
        return self._predict(self._select(item))

    def _select(self, item):
        """The keyframe's window and sparse depth (a :class:`_Selected`), a restored
        :class:`MappedKeyframe` as it is, or None (no window). Calls must come in queue order:
        the keyframe map releases the images of keyframes no later window needs."""
        if isinstance(item, MappedKeyframe):   # restored from a checkpoint: no MVS
            return item
        keyframe_id = item
        gt_pose, gt_depth = self._truth.pop(keyframe_id, (None, None))
        history = declared(self.selector, KeyframeSelector, "history")
        if history is not None:  # later references are newer: older keyframes are no source
            self.keyframe_map.release_before(keyframe_id, history)
        ref = self.keyframe_map.get(keyframe_id)
        where = {"keyframe_id": keyframe_id, "frame_index": ref.frame_index, "timestamp_ns": ref.timestamp_ns}
        with self.timer.time("selection"):
            ok, window = self._call("keyframes", lambda: self.selector.select(self.keyframe_map, keyframe_id),
                                    where, lambda w: _released_sources(w, history))
        if not ok or window is None:
            return None
        if any(self.keyframe_map.is_provisional(k.keyframe_id) for k in (window.reference, *window.sources)):
            self._predicted_provisional.add(keyframe_id)
        sparse = sparse_depth_map(window.reference.observations, window.reference.camera, self.sparse_max_depth,
                                  self.sparse_max_reproj_error)
        return _Selected(window, sparse, where, gt_pose, gt_depth)

    def _predict(self, selected) -> MappedKeyframe | None:
        """Completion and MVS of a selected window; safe on several threads at once when the
        completer and the MVS declare ``concurrent``."""
        if selected is None or isinstance(selected, MappedKeyframe):
            return selected
        window, sparse, where = selected.window, selected.sparse, selected.where
        ref = window.reference
        shape = (ref.camera.height, ref.camera.width)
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
        poses = np.stack([np.asarray(k.world_T_cam, np.float64) for k in (ref, *window.sources)])
        return MappedKeyframe(ref, tuple(s.keyframe_id for s in window.sources), sparse, prior, prediction,
                              gt_world_T_cam=selected.gt_pose, gt_depth=selected.gt_depth, window_poses=poses)

    def _fuse(self, mapped: MappedKeyframe) -> None:
        """Fuse a predicted keyframe; one whose window held a provisional keyframe
        (:class:`~smapkit.core.interfaces.KeyframeMap`) when it was selected is held until the
        tracker settles it (:meth:`fuse_settled`)."""
        held = not mapped.restored and mapped.keyframe.keyframe_id in self._predicted_provisional
        if held:
            with self._held_lock:
                self._held.append((mapped, self._take_queued(mapped)))
        self.fuse_settled()
        if not held:
            self._integrate(mapped)

    def fuse_settled(self, everything: bool = False) -> None:
        """Fuse the held keyframes that are no longer provisional (``everything``: all of them,
        at the end of a run), in the order they came, each at its pose now with its depth times
        its window's scale change since the prediction
        (:func:`~smapkit.mapping.final_poses.bounded_window_scale`, the re-fusion's bound)."""
        with self._held_lock:
            due, still = [], []
            for held in self._held:
                settled = everything or not self.keyframe_map.is_provisional(held[0].keyframe.keyframe_id)
                (due if settled else still).append(held)
            self._held = still
        for mapped, queued in due:
            self._predicted_provisional.discard(mapped.keyframe.keyframe_id)
            ids = (mapped.keyframe.keyframe_id, *mapped.source_ids)
            now = np.stack([np.asarray(self.keyframe_map.get(i).world_T_cam, np.float64) for i in ids])
            scale, rejected = bounded_window_scale(mapped.window_poses, now, RefusionSettings.max_scale_change)
            stats = self.result.held
            if rejected:
                stats["scale_rejected"] = stats.get("scale_rejected", 0) + 1
            stats["keyframes"] = stats.get("keyframes", 0) + 1
            stats["scale_min"] = round(min(stats.get("scale_min", scale), scale), 4)
            stats["scale_max"] = round(max(stats.get("scale_max", scale), scale), 4)
            pred = mapped.prediction
            depth = (pred.depth * np.float32(scale)).astype(np.float32)
            # the scaled depth belongs to the window's poses now (a final re-fusion scales from them)
            scaled = replace(mapped, prediction=replace(pred, depth=depth), window_poses=now)
            self._integrate(scaled, (queued[0], True) if queued is not None else None)

    def _integrate(self, mapped: MappedKeyframe, queued=_QUEUED) -> None:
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
            self._note_latency(mapped, self._take_queued(mapped) if queued is _QUEUED else queued)
        # what outputs need, at the pose it was fused at (the tracker may have refined it since
        # its depth was predicted): keyframes/poses.txt and the fused-depth scores use it
        keep = self.refuse_moved     # the final re-fusion needs the image and the confidence
        mapped = replace(mapped, keyframe=replace(kf, image=kf.image if keep else None,
                                                  world_T_cam=np.array(world_T_cam, np.float64)),
                         sparse_depth=None, prior=None,
                         prediction=mapped.prediction if keep else replace(mapped.prediction, confidence=None))
        self.result.mapped.append(mapped)
        self._fusions += 1
        if self.on_keyframe is not None:
            self.on_keyframe(mapped)
        if self.checkpoint_every and self.on_checkpoint is not None and not mapped.restored \
                and len(self.result.mapped) % self.checkpoint_every == 0:
            with self.timer.time("checkpoint"):
                self.on_checkpoint(self.result)
        self._mesh_for_observers(where)

    # --- the observers' meshes (smapkit.mapping.mesher) ---------------------------------
    @property
    def meshes_for_observers(self) -> bool:
        return bool(self.observers) and (self.mesh_every > 0 or self.mesh_every_s > 0)

    def _mesh_for_observers(self, where: dict) -> None:
        """After a fusion: ask the background mesher, or extract inline when a mesh is due."""
        if not self.meshes_for_observers:
            return
        counted = self.mesh_every > 0 and self._fusions % self.mesh_every == 0
        if self.mesher is not None:   # its own clock keeps mesh_every_s
            if counted:
                self.mesher.request()
            return
        if not (counted or (self.mesh_every_s > 0 and time.monotonic() - self._last_mesh_at >= self.mesh_every_s)):
            return
        self._last_mesh_at = time.monotonic()
        t0 = time.perf_counter()
        ok, mesh = self._call("fuser", self.live_mesh or self.fuser.extract_mesh, where)
        if ok and mesh is not None:
            self.timer.record("meshing", (time.perf_counter() - t0) * 1e3)
            self._deliver_mesh(mesh)

    def _deliver_mesh(self, mesh) -> None:
        for ob in self.observers:
            ob.on_mesh(mesh)

    def _take_queued(self, mapped: MappedKeyframe) -> tuple[float | None, bool] | None:
        """``(read_at, late)`` of a keyframe sent to the depth stage. Keyframes reach fusion in
        the order they were queued; the ones before it that did not (dropped, failed, no
        window) leave the queue here."""
        while self._queued_at and not mapped.restored:
            keyframe_id, read_at, late = self._queued_at.popleft()
            if keyframe_id == mapped.keyframe.keyframe_id:
                return read_at, late
        return None

    def _note_latency(self, mapped: MappedKeyframe, queued: tuple[float | None, bool] | None) -> None:
        """Seconds from reading a keyframe's frame to the end of its integration, apart for the
        keyframes the tracker posed (or settled) only after their frame (``latency_late_s``)."""
        if queued is not None and queued[0] is not None:
            read_at, late = queued
            (self.result.latency_late_s if late else self.result.latency_s).append(time.perf_counter() - read_at)
