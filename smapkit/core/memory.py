"""Keep freed memory in the process (glibc): large tensors stop costing page faults.

glibc serves an allocation above its mmap threshold (128 KiB at start, adapting up to 32 MiB)
with a fresh ``mmap`` and returns it to the kernel on ``free``, and it trims the heap's top
above its trim threshold. Torch allocates every intermediate CPU tensor anew, so a plane
sweep or a network forward that makes a few hundred 1-10 MB tensors, or a training step with
its 50-200 MB activations, touches fresh pages each time: every 4 KiB page faults and is
zeroed by the kernel before the first write. Here no block is mmapped (glibc's ``M_MMAP_MAX``
0: every block comes from a heap, a large one from the main heap) and the heap's top is
trimmed only above 1 GiB, so a freed block serves the next tensor of its size.

Measured (``benchmarks/results/allocator.md``): the photometric check of ``mvs=spa_checked``
and the networks per keyframe, one thread, with and without.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
TRIM_THRESHOLD_BYTES = 1024 * 1024 * 1024
"""Free memory at the heap's top kept before glibc gives it back (1 GiB)."""

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """No mmapped blocks and a 1 GiB trim threshold for glibc in this process (and children it
    forks), once.

    Returns True when applied (or already), False where the C library is not glibc (macOS,
    musl): there it is a no-op and a debug line says so."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        log.debug("keep_freed_memory: no mallopt in the C library (%s); allocator left as it is", name)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    _applied = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    if not _applied:
        log.debug("keep_freed_memory: mallopt refused the settings; allocator left as it is")
    return _applied
