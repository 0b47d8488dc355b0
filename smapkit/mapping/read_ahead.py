"""Frames read ahead of tracking, in a thread of their own (``pipeline.read_ahead``).

With the tracker in its own process (:mod:`.tracker_process`) the pipeline's main thread and
the tracker take turns: the main thread reads a frame (decoding its image and, where the
dataset has it, its ground-truth depth), sends it and waits for the tracker's reply, and only
then reads the next. That chain is the run's critical path (the depth stage never made it wait
on the default sequence), and the reading in it was most of the main thread's CPU while
mapping (3.5 of 4.9 s in a py-spy profile of a default run). :class:`ReadAhead` iterates the
dataset in a thread named ``smapkit-reader``, at most ``ahead`` frames in front of the frame
being tracked, so the next frame is decoded while the tracker works on this one.

The frames come out in the dataset's order; an exception the dataset raises (a bad file: one
clear error) is raised where it happened, after the frames read before it. The thread stops
when the frames are consumed, when the consumer stops early (:meth:`ReadAhead.close`, also
called when the iteration ends), and it never outlives the run's process (daemon).
"""
from __future__ import annotations

import queue
import threading
from typing import Iterable, Iterator

from smapkit.core.os_threads import name_this_thread

_FRAME, _END, _ERROR = "frame", "end", "error"


class ReadAhead:
    """Iterate ``frames`` in a thread, at most ``ahead`` (>= 1) items in front of the consumer."""

    def __init__(self, frames: Iterable, ahead: int) -> None:
        if ahead < 1:
            raise ValueError(f"ReadAhead: ahead must be >= 1, got {ahead}")
        self._queue: queue.Queue = queue.Queue(maxsize=int(ahead))
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(frames,), name="smapkit-reader", daemon=True)
        self._thread.start()

    def _read(self, frames: Iterable) -> None:
        name_this_thread("smapkit-reader")
        try:
            for frame in frames:
                if not self._hand_on((_FRAME, frame)):
                    return
        except BaseException as exc:   # noqa: BLE001 - raised again in the consumer
            self._hand_on((_ERROR, exc))
            return
        self._hand_on((_END, None))

    def _hand_on(self, item) -> bool:
        """Queue ``item``, waiting for room; False when the consumer closed meanwhile."""
        while not self._closed.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> Iterator:
        try:
            while True:
                kind, value = self._queue.get()
                if kind == _END:
                    return
                if kind == _ERROR:
                    raise value
                yield value
        finally:
            self.close()

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop reading; waits up to ``timeout_s`` for the frame being read."""
        self._closed.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    @property
    def reading(self) -> bool:
        """Whether the reading thread is still alive."""
        return self._thread.is_alive()
