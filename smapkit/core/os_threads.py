"""The operating system's view of smapkit's threads: their names and priorities.

Linux shows a thread's name in ``/proc/<pid>/task/<tid>/comm``, ``top -H``, ``ps -L`` and
py-spy, so a run's threads read ``smapkit-tracker``, ``smapkit-depth-0``, ``smapkit-fusion``
or ``smapkit-mesher`` there instead of all ``python`` (``benchmarks/cpu_timeline.py`` reads
them). Elsewhere, and where the call is refused, both functions do nothing.
"""
from __future__ import annotations

import ctypes
import functools
import logging
import os
import sys
import threading

log = logging.getLogger(__name__)

_PR_SET_NAME = 15        # prctl option (linux/prctl.h)
_NAME_BYTES = 15         # the kernel keeps 15 bytes and the terminating zero


@functools.lru_cache(maxsize=1)
def _libc() -> ctypes.CDLL:
    """The C library already loaded into the process (no library search, loaded once)."""
    return ctypes.CDLL(None, use_errno=True)


def name_this_thread(name: str) -> str | None:
    """Give the calling thread ``name`` (cut to 15 bytes) as the OS sees it; returns the name
    set, or None where it cannot be set (not Linux, no libc, refused)."""
    if not sys.platform.startswith("linux"):
        return None
    short = name.encode("ascii", "replace")[:_NAME_BYTES]
    try:
        if _libc().prctl(_PR_SET_NAME, ctypes.c_char_p(short), 0, 0, 0) != 0:
            return None
    except (OSError, AttributeError) as exc:
        log.debug("could not name thread %s: %s", name, exc)
        return None
    return short.decode("ascii")


def lower_priority(increment: int) -> None:
    """Add ``increment`` to the calling thread's niceness (Linux: per thread; elsewhere, and
    when not allowed, nothing)."""
    if increment <= 0 or not hasattr(os, "setpriority"):
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + int(increment)))
    except OSError as exc:
        log.debug("could not lower the thread's priority: %s", exc)
