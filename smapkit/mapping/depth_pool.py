"""Several depth workers for one pipeline (``pipeline.depth_workers``): keyframes side by side.

The depth stage (selection, sparse depth, completion, MVS) is the slowest of a run, and one
thread of it leaves a core idle while tracking waits for room in its queue. With ``n``
workers, each takes the next queued keyframe; three rules keep the result that of one worker:

- selection runs one keyframe at a time, in queue order (the keyframe map releases the
  images of keyframes no later window needs, so a later reference must not select first);
- completion and MVS run side by side (only when both plugins declare ``concurrent``);
- predictions reach fusion in queue order, so the map integrates what one worker would have.

A worker that raises records the error and goes on draining its queue (the pipeline stops
mapping new keyframes, as with one worker); the last worker to see the end marker passes it on.
"""
from __future__ import annotations

import queue
import threading
from typing import Callable

from smapkit.core.os_threads import name_this_thread

_NOTHING = object()   # a keyframe that produced nothing to fuse (dropped, no window, failed)


class DepthPool:
    """``n`` threads named ``smapkit-depth-<i>`` between ``inbox`` and ``outbox``.

    ``select(item)`` and ``predict(selected)`` are the two halves of the pipeline's depth step;
    ``skip(item)`` tells whether to drop an item unprocessed (a stop or a failure; the pipeline
    counts and forgets it); ``put(outbox, prediction)`` hands a prediction on (may wait);
    ``on_error(exc)`` records a worker's exception; ``busy`` maps ``depth-<i>`` to "inside a step".
    """

    def __init__(self, n: int, inbox: queue.Queue, outbox: queue.Queue, done, *,
                 select: Callable, predict: Callable, skip: Callable[[object], bool],
                 put: Callable, on_error: Callable[[BaseException], None], busy: dict) -> None:
        self.inbox, self.outbox, self.done = inbox, outbox, done
        self._select, self._predict, self._skip, self._put = select, predict, skip, put
        self._on_error, self.busy = on_error, busy
        self._take = threading.Lock()            # get + sequence number, atomically
        self._taken = 0
        self._turn = threading.Condition()       # whose selection it is
        self._selecting = 0
        self._ready = threading.Condition()      # finished, in order
        self._finished: dict[int, object] = {}
        self._next_out = 0
        self._alive = n
        self._alive_lock = threading.Lock()
        self.threads = [threading.Thread(target=self._loop, args=(f"depth-{i}",), name=f"smapkit-depth-{i}",
                                         daemon=True) for i in range(n)]
        for thread in self.threads:
            thread.start()

    def _loop(self, name: str) -> None:
        name_this_thread(f"smapkit-{name}")
        try:
            while True:
                with self._take:
                    item = self.inbox.get()
                    if item is self.done:
                        self.inbox.put(self.done)   # for the next worker (there is room: we took one)
                        return
                    seq, self._taken = self._taken, self._taken + 1
                self.busy[name] = True  # set before the skip check (see Pipeline._close)
                try:
                    self._deliver(seq, self._step(seq, item))
                finally:
                    self.busy[name] = False
        finally:
            with self._alive_lock:
                self._alive -= 1
                last = self._alive == 0
            if last:
                self.outbox.put(self.done)

    def _step(self, seq: int, item):
        """The keyframe's prediction, or _NOTHING; never raises (errors go to ``on_error``)."""
        selected = _NOTHING
        with self._turn:
            self._turn.wait_for(lambda: self._selecting == seq)
            try:
                if not self._skip(item):
                    selected = self._select(item)
            except BaseException as exc:
                self._on_error(exc)
            finally:
                self._selecting += 1
                self._turn.notify_all()
        if selected is _NOTHING or selected is None:
            return _NOTHING
        try:
            out = self._predict(selected)
        except BaseException as exc:
            self._on_error(exc)
            return _NOTHING
        return _NOTHING if out is None else out

    def _deliver(self, seq: int, out) -> None:
        """Hand on every finished prediction whose predecessors are all handed on."""
        with self._ready:
            self._finished[seq] = out
            while self._next_out in self._finished:
                ready = self._finished.pop(self._next_out)
                self._next_out += 1
                if ready is not _NOTHING:
                    self._put(self.outbox, ready)
