"""Keep freed memory in the process (glibc): large tensors stop costing page faults.

glibc serves an allocation above its mmap threshold (128 KiB at start, adapting up to 32 MiB)
with a fresh ``mmap`` and returns it to the kernel on ``free``, and it trims the heap's top
above its trim threshold. Torch allocates every intermediate CPU tensor anew, so a plane
sweep or a network forward that makes a few hundred 1-10 MB tensors, or a training step with
its 50-200 MB activations, touches fresh pages each time: every 4 KiB page faults and is
zeroed by the kernel before the first write. Here blocks up to 32 MiB come from a heap and the
heap's top is trimmed only above 1 GiB, so a freed block serves the next tensor of its size;
with ``large_blocks`` no block is mmapped at all (glibc's ``M_MMAP_MAX`` 0: a larger one comes
from the main heap, under its lock), which a single-threaded training process wants and the
multi-threaded pipeline does not.

Measured (``benchmarks/results/allocator.md``; the pipeline in the runtime table and
README's speed section): the photometric check, the networks and a training step, one thread.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
"""glibc's largest mmap threshold on 64-bit systems: blocks up to it come from a heap."""
TRIM_THRESHOLD_BYTES = 1024 * 1024 * 1024
"""Free memory at the heap's top kept before glibc gives it back (1 GiB)."""

_applied: dict[bool, bool] = {}


def keep_freed_memory(large_blocks: bool = False) -> bool:
    """glibc's mmap threshold at 32 MiB and its trim threshold at 1 GiB for this process (and
    children it forks); with ``large_blocks`` no block mmapped at all. Once per setting.

    Returns True when applied (or already), False where the C library is not glibc (macOS,
    musl): there it is a no-op and a debug line says so."""
    if large_blocks in _applied:
        return _applied[large_blocks]
    _applied[large_blocks] = False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        log.debug("keep_freed_memory: no mallopt in the C library (%s); allocator left as it is", name)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    settings = [(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)]
    if large_blocks:
        settings.append((_M_MMAP_MAX, 0))
    ok = all(bool(mallopt(option, value)) for option, value in settings)
    if not ok:
        log.debug("keep_freed_memory: mallopt refused the settings; allocator left as it is")
    _applied[large_blocks] = ok
    return ok
