"""Independent solves in a forked copy of the tracker's process (``tracker.init_parallel``).

The moving start solves its window from a dozen scales, one after the other, while mapping
waits for its first metric pose (the default sequence: 11 solves, 2.2 of the 2.9 s of the
start's frame; ``benchmarks/results/tracker_stalls.md``). GTSAM holds Python's lock while it
solves, so threads cannot share that work; a forked copy of the process can: it starts with
the tracker's whole state (copy on write), solves its share, sends the results back pickled
(``gtsam.Values`` pickle) and exits, while this process solves the rest. The solves are the
same on the same data, so the start is the one a single process makes.

Forking is safe only when no other thread of this process holds a lock the copy may need
(logging, a queue): :func:`can_fork` allows it in a process with one Python thread on Linux,
which is the tracker's own process (``pipeline.tracker_process``) or a benchmark; elsewhere,
and whenever the copy fails, the caller solves everything itself.
"""
from __future__ import annotations

import os
import pickle
import sys
import threading
from typing import Callable, Sequence


def can_fork() -> bool:
    """Linux, and this process runs one Python thread."""
    return sys.platform.startswith("linux") and hasattr(os, "fork") and threading.active_count() == 1


class ForkedSolves:
    """``fn(item)`` for each of ``items`` in a forked copy of this process, started at once;
    :meth:`results` waits for them (None if the copy failed: solve them here instead)."""

    def __init__(self, fn: Callable, items: Sequence) -> None:
        self.items = list(items)
        self._pid, self._read = None, None
        try:
            read, write = os.pipe()
            pid = os.fork()
        except OSError:
            return
        if pid == 0:                       # the copy: solve, send, exit without cleaning up
            try:
                os.close(read)
                try:
                    data = pickle.dumps(("ok", [fn(item) for item in self.items]))
                except BaseException as exc:   # noqa: BLE001 - the parent solves them instead
                    data = pickle.dumps(("error", f"{type(exc).__name__}: {exc}"))
                with os.fdopen(write, "wb") as out:
                    out.write(data)
            finally:
                os._exit(0)
        os.close(write)
        self._pid, self._read = pid, read

    def results(self) -> list | None:
        if self._pid is None:
            return None
        try:
            with os.fdopen(self._read, "rb") as inp:
                data = inp.read()
        finally:
            os.waitpid(self._pid, 0)
            self._pid = None
        try:
            status, out = pickle.loads(data)
        except Exception:                  # the copy died before it sent anything
            return None
        return out if status == "ok" else None
