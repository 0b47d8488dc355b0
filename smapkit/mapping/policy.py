"""The pipeline's policies and checks: the fault policy, stop requests, and the checks on
what stages return (rigid poses, finite depth of the right shape, sources within the
selector's history). :mod:`smapkit.mapping.pipeline` re-exports the public names.
"""
from __future__ import annotations

import logging
import resource
import threading
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from smapkit.core.types import Mesh

log = logging.getLogger("smapkit.mapping.pipeline")


@dataclass
class Fault:
    """One stage failure: which stage and plugin, on which keyframe or frame, and what."""

    group: str
    plugin: str
    what: str
    keyframe_id: int | None = None
    frame_index: int | None = None
    timestamp_ns: int | None = None

    def where(self) -> str:
        parts = []
        if self.keyframe_id is not None:
            parts.append(f"keyframe {self.keyframe_id}")
        if self.frame_index is not None:
            parts.append(f"frame {self.frame_index}")
        if self.timestamp_ns is not None:
            parts.append(f"t={self.timestamp_ns} ns")
        return ", ".join(parts) or "the run"

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if v is not None}


class StageError(RuntimeError):
    """A stage failed and the fault policy stops the run (``raise``, or too many in a row).

    The message names the plugin and the keyframe (or frame); ``fault`` holds the details
    and ``__cause__`` the plugin's own exception, when it raised one.
    """

    def __init__(self, message: str, fault: Fault) -> None:
        super().__init__(message)
        self.fault = fault


class FaultPolicy:
    """Counts stage failures and decides whether the run goes on (thread-safe)."""

    KEEP = 20  # faults listed in full in metrics.json; the rest are only counted

    def __init__(self, mode: str = "skip", max_consecutive: int = 10,
                 names: dict[str, str] | None = None) -> None:
        if mode not in ("skip", "raise"):
            raise ValueError(f"on_stage_error must be 'skip' or 'raise', got {mode!r}")
        self.mode, self.max_consecutive = mode, max(0, int(max_consecutive))
        self.names = dict(names or {})
        self._lock = threading.Lock()
        self.counts: dict[str, int] = defaultdict(int)
        self._in_a_row: dict[str, int] = defaultdict(int)
        self.faults: list[Fault] = []

    def succeeded(self, group: str) -> None:
        self._in_a_row[group] = 0

    def failed(self, group: str, what: str, exc: BaseException | None = None, **where) -> None:
        """Record a failure; raises :class:`StageError` when the policy stops the run."""
        fault = Fault(group, self.names.get(group, group), what, **where)
        with self._lock:
            self.counts[group] += 1
            self._in_a_row[group] += 1
            in_a_row = self._in_a_row[group]
            if len(self.faults) < self.KEEP:
                self.faults.append(fault)
        label = f"{group}={fault.plugin}"
        if self.mode == "raise":
            raise StageError(f"{label} failed on {fault.where()}: {what}", fault) from exc
        if self.max_consecutive and in_a_row >= self.max_consecutive:
            raise StageError(f"{label} failed {in_a_row} times in a row (pipeline."
                             f"max_consecutive_failures={self.max_consecutive}); stopping. "
                             f"Last failure on {fault.where()}: {what}", fault) from exc
        log.warning("%s failed on %s: %s; skipped (pipeline.on_stage_error=skip)", label,
                    fault.where(), what)

    def summary(self) -> dict:
        with self._lock:
            return {"policy": self.mode, "max_consecutive_failures": self.max_consecutive,
                    "counts": dict(self.counts), "total": int(sum(self.counts.values())),
                    "first": [f.as_dict() for f in self.faults]}


class StopRequest:
    """Stop requests from signal handlers or other threads.

    The first :meth:`request` asks for a graceful stop (no more frames, map what is queued),
    a second one for an immediate stop. Only plain attribute writes happen here (no locks),
    so a signal handler may call it at any point of the main thread.
    """

    def __init__(self) -> None:
        self.count = 0
        self.reason: str | None = None       # e.g. "SIGTERM"
        self.first_at: float | None = None   # time.monotonic() of the first request
        self.phase = "setup"                 # "setup", "running" or "writing" (set by the runner)

    def request(self, reason: str) -> None:
        if self.count == 0:
            self.reason, self.first_at = reason, time.monotonic()
        self.count += 1

    @property
    def stop_reading(self) -> bool:
        return self.count >= 1

    @property
    def stop_now(self) -> bool:
        return self.count >= 2


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB (Linux: ``ru_maxrss`` in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def is_rigid(T: np.ndarray, atol: float = 1e-4) -> bool:
    """Whether ``T`` is a finite 4x4 rigid transform (orthonormal rotation, det +1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return False
    R = T[:3, :3]
    return (np.allclose(T[3], [0, 0, 0, 1], atol=atol) and np.allclose(R.T @ R, np.eye(3), atol=atol)
            and abs(np.linalg.det(R) - 1.0) < atol)


def canonical_mesh(mesh: Mesh) -> Mesh:
    """The same surface in a canonical order: vertices sorted by (x, y, z, colour), each
    triangle rotated to start at its lowest index (orientation kept), triangles sorted.

    Multithreaded fusers (Open3D's marching cubes) emit the same vertices in a run-dependent
    order; the canonical order makes the mesh, and the scores sampled on it, reproducible.
    """
    v = np.asarray(mesh.vertices)
    if len(v) == 0:
        return mesh
    keys = [v[:, 2], v[:, 1], v[:, 0]]
    if mesh.vertex_colors is not None:
        c = np.asarray(mesh.vertex_colors)
        keys = [c[:, 2], c[:, 1], c[:, 0]] + keys
    order = np.lexsort(keys)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    tri = rank[np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)]
    if len(tri):
        first = np.argmin(tri, axis=1)[:, None]
        tri = np.take_along_axis(tri, (first + np.arange(3)) % 3, axis=1)
        tri = tri[np.lexsort((tri[:, 2], tri[:, 1], tri[:, 0]))]
    colors = None if mesh.vertex_colors is None else np.asarray(mesh.vertex_colors)[order]
    return Mesh(v[order], tri.astype(np.asarray(mesh.triangles).dtype, copy=False), colors)


def _depth_problem(depth: np.ndarray, shape: tuple[int, int]) -> str | None:
    depth = np.asarray(depth)
    if depth.shape != shape:
        return f"returned depth of shape {depth.shape}, expected {shape}"
    if not np.isfinite(depth).all():
        return f"returned NaN/inf depth ({int((~np.isfinite(depth)).sum())} pixels)"
    return None


def _released_sources(window, history: int | None) -> str | None:
    if window is None:
        return None
    old = [s.keyframe_id for s in window.sources if s.image is None]
    if old:
        return (f"returned source keyframes {old} from beyond its history={history} (their images "
                f"were released); a selector must declare how far back it looks")
    return None
