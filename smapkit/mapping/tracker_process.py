"""The tracker in a process of its own (``pipeline.tracker_process``).

GTSAM's Python bindings hold the interpreter lock while they solve, so with the tracker in
the pipeline's process the depth threads cannot run Python (nor start a torch call) during
the visual-inertial start, the sliding-window updates and the history refinements: the
default run then uses little more than one core of two. :class:`ProcessTracker` runs the
configured tracker plugin in a child process (``spawn``) and stands in for it in the
pipeline, so tracking and depth run on both cores.

Protocol, one request and one reply at a time over a pipe: the parent sends a frame (as
:func:`~smapkit.core.capabilities.handed_to` gives it) and waits; the child tracks it and
replies with the :class:`~smapkit.core.types.TrackingResult`, the changes its tracker made
to the child's :class:`~smapkit.core.interfaces.KeyframeMap` (added keyframes, updated poses,
covisibility, settled keyframes), which the parent applies to the pipeline's map in the same
order, and the log records the child made, which the parent logs. An exception in the
child is raised in the parent (the same type when it pickles, else a :class:`RuntimeError`
with its text), so the pipeline's fault policy treats it as it would in-process. The child's
map keeps no images (the tracker plugins read none back from it). ``stats()`` and ``stage_timing_ms()`` are
fetched at :meth:`ProcessTracker.finish`, when the child ends.

Frames sent ahead (:meth:`ProcessTracker.send_ahead`, at most :data:`IN_FLIGHT` requests
unanswered): the pipeline sends the next frame before it waits for the reply to this one, so
the child starts on it as soon as it has replied instead of waiting for the parent's turn (in
the default run it waited 2.0 s of a 20-25 s run for its next frame). Requests go out in order
from a thread of their own (``smapkit-sender``): a frame and a reply can each be larger than
the pipe holds, and a send that waits for the child to read must not keep the parent from
reading the child's reply. The child answers in order, so replies, their map changes and their
log records reach the parent in the frames' order. A reply still owed when another request
comes (a run stopped early) is received first: its map changes apply, its result is dropped.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import pickle
import queue
import threading
import traceback
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from smapkit.core.capabilities import declared
from smapkit.core.errors import SmapkitError
from smapkit.core.os_threads import name_this_thread
from smapkit.core.interfaces import KeyframeMap, Tracker

log = logging.getLogger(__name__)

IN_FLIGHT = 2
"""Requests a :class:`ProcessTracker` may have sent and not yet had answered (this frame and
the next one)."""

_ATTRIBUTES = ("reads_ground_truth", "scale_observable", "trajectory_align", "claims_accuracy", "recovers_frames",
               "own_process")
_OPTIONAL = ("flush", "stats", "stage_timing_ms")   # rig_problem: the runner asks the local instance


class _RecordingMap(KeyframeMap):
    """The child's map: records each change for the parent; keeps keyframes without images."""

    def __init__(self) -> None:
        super().__init__(keep_ground_truth=True)
        self.changes: list[tuple] = []

    def add(self, keyframe, provisional: bool = False) -> None:
        self.changes.append(("add", keyframe, provisional))
        super().add(replace(keyframe, image=None, gt_depth=None), provisional)

    def settle(self, keyframe_ids=None) -> None:
        self.changes.append(("settle", None if keyframe_ids is None else list(keyframe_ids)))
        super().settle(keyframe_ids)

    def update_pose(self, keyframe_id: int, world_T_cam: np.ndarray) -> None:
        self.changes.append(("pose", keyframe_id, np.array(world_T_cam, np.float64)))
        super().update_pose(keyframe_id, world_T_cam)

    def set_covisibility(self, a: int, b: int, weight: int) -> None:
        self.changes.append(("covisibility", a, b, weight))
        super().set_covisibility(a, b, weight)

    def take(self) -> list[tuple]:
        changes, self.changes = self.changes, []
        return changes


def apply_changes(keyframe_map: KeyframeMap, changes: list[tuple]) -> None:
    """Make on ``keyframe_map``, in order, the changes a :class:`_RecordingMap` recorded."""
    for kind, *rest in changes:
        if kind == "add":
            keyframe_map.add(*rest)
        elif kind == "pose":
            keyframe_map.update_pose(*rest)
        elif kind == "settle":
            keyframe_map.settle(*rest)
        else:
            keyframe_map.set_covisibility(*rest)


class _Records(logging.Handler):
    """Collects the child's log records (message formatted) to ship with the next reply."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        record.msg, record.args, record.exc_info, record.exc_text = record.getMessage(), None, None, None
        self.records.append(record)

    def take(self) -> list[logging.LogRecord]:
        records, self.records = self.records, []
        return records


def _picklable(exc: BaseException) -> BaseException:
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _serve(conn, name: str, config: Any, rig, opencv_threads: int | None, log_level: int,
           keep_freed: bool = False) -> None:
    """The child: build tracker ``name`` from ``config``, start it on ``rig``, answer requests
    (``keep_freed``: :func:`smapkit.core.memory.keep_freed_memory` as the parent did)."""
    import signal

    if keep_freed:
        from smapkit.core.memory import keep_freed_memory
        keep_freed_memory()

    for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:      # stops are the parent's (its handlers, its grace time); the child
            signal.signal(sig, signal.SIG_IGN)   # ends when the parent closes it or goes away
    name_this_thread("smapkit-tracker")
    records = _Records()
    root = logging.getLogger()
    root.handlers[:] = [records]
    root.setLevel(log_level)
    try:
        if opencv_threads is not None:
            import cv2
            cv2.setNumThreads(int(opencv_threads))
        from smapkit.core.registry import default_registry
        tracker = default_registry().build("tracker", name, config)
        kmap = _RecordingMap()
        tracker.start(rig, kmap)
    except BaseException as exc:
        conn.send(("error", _picklable(exc), [], records.take(), traceback.format_exc()))
        return
    conn.send(("ok", None, kmap.take(), records.take(), ""))
    while True:
        try:
            op, *args = conn.recv()
        except EOFError:         # the parent is gone
            return
        try:
            if op == "track":
                out = tracker.track(args[0])
            elif op == "flush":
                out = tuple(tracker.flush())
            elif op == "finish":
                tracker.finish()
                out = {m: getattr(tracker, m)() for m in ("stats", "stage_timing_ms") if callable(getattr(tracker, m, None))}
            else:   # "close"
                conn.send(("ok", None, [], records.take(), ""))
                return
            conn.send(("ok", out, kmap.take(), records.take(), ""))
        except BaseException as exc:
            conn.send(("error", _picklable(exc), kmap.take(), records.take(), traceback.format_exc()))


class _Sender:
    """Sends messages over ``conn`` in order, from a thread of its own."""

    def __init__(self, conn) -> None:
        self._conn, self._queue = conn, queue.Queue()
        self._thread = threading.Thread(target=self._loop, name="smapkit-sender", daemon=True)
        self._thread.start()

    def send(self, message) -> None:
        self._queue.put(message)

    def _loop(self) -> None:
        name_this_thread("smapkit-sender")
        while (message := self._queue.get()) is not None:
            try:
                self._conn.send(message)
            except OSError as exc:   # the child is gone: the receiving side reports it
                log.debug("tracker process: send failed (%s)", exc)
                return

    def close(self, timeout_s: float = 5.0) -> None:
        self._queue.put(None)
        self._thread.join(timeout_s)


def process_tracker(name: str, config: Any, local: Tracker, opencv_threads: int | None = None,
                    keep_freed_memory: bool = False) -> "ProcessTracker":
    """A :class:`ProcessTracker` for plugin ``name`` that declares the optional methods
    (``flush``, ``stats``, ...; :mod:`smapkit.core.capabilities`) ``local`` has, and no others."""
    missing = {m: None for m in _OPTIONAL if not callable(getattr(local, m, None))}   # None: not implemented
    cls = type(f"ProcessTracker[{name}]", (ProcessTracker,), missing) if missing else ProcessTracker
    return cls(name, config, local, opencv_threads, keep_freed_memory)


class ProcessTracker(Tracker):
    """Stands in for tracker plugin ``name`` (built from ``config``) run in a child process;
    build it with :func:`process_tracker`.

    ``local`` is an instance of the same plugin built in this process: its capability
    attributes (``reads_ground_truth``, ``recovers_frames``, ...) are what this stand-in
    declares (the runner checks the rig on it before the stand-in replaces it).
    """

    def __init__(self, name: str, config: Any, local: Tracker, opencv_threads: int | None = None,
                 keep_freed_memory: bool = False) -> None:
        self.name, self.config, self.opencv_threads = name, config, opencv_threads
        self.keep_freed_memory = keep_freed_memory
        for attr in _ATTRIBUTES:
            setattr(self, attr, declared(local, Tracker, attr))
        self._process = None
        self._conn = None
        self._sender: _Sender | None = None
        self._in_flight: deque = deque()   # (index, timestamp) of the frames sent, not answered
        self._finished: dict = {}

    def start(self, rig, keyframe_map: KeyframeMap) -> None:
        super().start(rig, keyframe_map)
        context = mp.get_context("spawn")
        self._conn, child = context.Pipe()
        self._sender = _Sender(self._conn)
        self._process = context.Process(target=_serve, name=f"smapkit-tracker-{self.name}", daemon=True,
                                        args=(child, self.name, self.config, rig, self.opencv_threads,
                                              logging.getLogger().getEffectiveLevel(), self.keep_freed_memory))
        self._process.start()
        child.close()
        self._reply()

    def send_ahead(self, frame) -> bool:
        """Send ``frame`` now; the :meth:`track` call for it then only waits for its reply.
        False (nothing sent) when :data:`IN_FLIGHT` requests are unanswered or the process ended."""
        if self._process is None or len(self._in_flight) >= IN_FLIGHT:
            return False
        self._sender.send(("track", frame))
        self._in_flight.append((frame.index, frame.timestamp_ns))
        return True

    def track(self, frame):
        if self._in_flight and self._in_flight[0] == (frame.index, frame.timestamp_ns):
            self._in_flight.popleft()
            return self._reply()
        return self._call("track", frame)

    def flush(self) -> tuple:
        return self._call("flush")

    def finish(self) -> None:
        if self._process is None:
            return
        try:
            self._finished = self._call("finish") or {}
            self._call("close")
        except SmapkitError as exc:   # the child is gone: the run keeps what it tracked
            log.error("%s", exc)
        finally:
            self._sender.close()
            self._process.join(timeout=10)
            if self._process.is_alive():
                self._process.kill()
            self._process = None

    def stats(self) -> dict:
        return self._finished.get("stats", {})

    def stage_timing_ms(self) -> dict:
        return self._finished.get("stage_timing_ms", {})

    def _call(self, op: str, *args):
        if self._process is None:
            raise SmapkitError(f"tracker={self.name} in its own process: {op} after the process ended")
        self._drop_in_flight()
        self._sender.send((op, *args))
        return self._reply()

    def _drop_in_flight(self) -> None:
        """Receive the replies to frames sent ahead that no :meth:`track` took: their map
        changes and log records apply, their results (or errors) are dropped."""
        while self._in_flight:
            index = self._in_flight.popleft()[0]
            try:
                self._reply()
            except SmapkitError:
                raise
            except Exception as exc:   # noqa: BLE001 - that frame's result is not wanted any more
                log.debug("tracker=%s: frame %d, sent ahead and not taken, failed: %s", self.name, index, exc)

    def _reply(self):
        try:
            status, out, changes, records, trace = self._conn.recv()
        except EOFError:
            code = self._process.exitcode if self._process is not None else None
            raise SmapkitError(f"tracker={self.name}: its process ended unexpectedly (exit code {code}); "
                               "run with pipeline.tracker_process=false to see the error in this process") from None
        for record in records:
            logging.getLogger(record.name).handle(record)
        apply_changes(self.keyframe_map, changes)
        if status == "error":
            log.debug("tracker=%s failed in its process:\n%s", self.name, trace)
            raise out
        return out
