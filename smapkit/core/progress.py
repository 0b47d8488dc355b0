"""Progress reports: a tqdm bar on a terminal, one log line every ``interval_s`` otherwise.

CI and cluster logs are not terminals, so they get short lines such as::

    mapping: 420/1000 frames (42%), 35 keyframes, 1.8 frames/s, 0.09x real time, ETA 5m22s

instead of a bar redrawn many times a second. :class:`Progress` serves any loop (rendering
synthetic data, training, benchmarks); :class:`RunProgress` is the pipeline's
:class:`~smapkit.mapping.results.Observer` (frames, keyframes, real-time factor, ETA).
"""
from __future__ import annotations

import logging
import sys
import threading
import time
from dataclasses import dataclass
from typing import Iterable, Iterator, Optional, TextIO, TypeVar

log = logging.getLogger("smapkit.core.progress")

T = TypeVar("T")


@dataclass
class ProgressOptions:
    """How a run reports progress."""

    enabled: bool = True      # false: no bar and no progress lines
    interval_s: float = 10.0  # off a terminal: one log line every this many seconds


def _duration(seconds: float) -> str:
    seconds = int(round(max(seconds, 0.0)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def _is_terminal(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class Progress:
    """Counts steps of a loop and reports them.

    Args:
        total: number of steps when known.
        desc: what is counted (``mapping``, ``rendering``, ``training``).
        unit: the step's name (``frame``, ``step``).
        interval_s: off a terminal, the least time between two log lines.
        stream: where the bar goes (stderr); ``terminal`` overrides the isatty() test.
        enabled: False reports nothing.
        initial: steps done before (a resumed run): counted, but not in the rate and ETA.
    """

    def __init__(self, total: Optional[int] = None, desc: str = "progress", unit: str = "step",
                 interval_s: float = 10.0, stream: Optional[TextIO] = None,
                 terminal: Optional[bool] = None, enabled: bool = True, initial: int = 0) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.interval_s = float(interval_s)
        self.initial = self.count = int(initial)
        self.stats: dict[str, object] = {}
        self.enabled = enabled
        self._lock = threading.Lock()
        self._t0 = time.perf_counter()
        self._last_line = self._t0
        self._last_postfix = 0.0
        stream = stream if stream is not None else sys.stderr
        on_terminal = _is_terminal(stream) if terminal is None else terminal
        self._bar = None
        if enabled and on_terminal:
            try:
                from tqdm import tqdm
            except ImportError:  # no tqdm: log lines on the terminal too
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=total, desc=desc, unit=unit, file=stream, dynamic_ncols=True,
                                 leave=True, initial=self.initial)
        self.lines: list[str] = []  # the log lines written (off a terminal)
        self._emitted: tuple = ()   # (count, stats) of the last line

    @property
    def on_terminal(self) -> bool:
        return self._bar is not None

    def update(self, n: int = 1, **stats) -> None:
        """Count ``n`` more steps; ``stats`` (loss=0.3, keyframes=12) are shown beside the count."""
        if not self.enabled:
            return
        with self._lock:
            self.count += n
            self.stats.update(stats)
            now = time.perf_counter()
            if self._bar is not None:
                if n:
                    self._bar.update(n)
                if stats and now - self._last_postfix > 0.2:
                    self._bar.set_postfix({k: _short(v) for k, v in self.stats.items()}, refresh=not n)
                    self._last_postfix = now
            elif now - self._last_line >= self.interval_s:
                self._last_line = now
                self._emit(now)

    def line(self, now: Optional[float] = None) -> str:
        """The one-line report: count, share, rate, stats and ETA."""
        now = time.perf_counter() if now is None else now
        elapsed = now - self._t0
        rate = (self.count - self.initial) / elapsed if elapsed > 0 else 0.0
        parts = [f"{self.count}/{self.total} {self.unit}s ({100 * self.count / self.total:.0f}%)"
                 if self.total else f"{self.count} {self.unit}s"]
        parts += [f"{_short(v)} {k}" for k, v in self.stats.items()]
        parts.append(f"{rate:.3g} {self.unit}s/s")
        if self.total and rate > 0 and self.count < self.total:
            parts.append(f"ETA {_duration((self.total - self.count) / rate)}")
        elif self.count > self.initial:
            parts.append(f"elapsed {_duration(elapsed)}")
        return f"{self.desc}: " + ", ".join(parts)

    def _emit(self, now: float) -> None:
        text = self.line(now)
        self.lines.append(text)
        self._emitted = (self.count, dict(self.stats))
        log.info("%s", text)

    def close(self) -> None:
        """End the bar, or write the final line."""
        if not self.enabled:
            return
        with self._lock:
            if self._bar is not None:
                self._bar.close()
            elif self.count > self.initial and self._emitted != (self.count, self.stats):  # not twice
                self._emit(time.perf_counter())
            self.enabled = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _short(value) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def track(iterable: Iterable[T], total: Optional[int] = None, desc: str = "progress",
          unit: str = "step", interval_s: float = 10.0, enabled: bool = True) -> Iterator[T]:
    """``for x in track(items, desc="rendering", unit="frame"):`` with a :class:`Progress`."""
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    with Progress(total, desc, unit, interval_s, enabled=enabled) as progress:
        for item in iterable:
            yield item
            progress.update()


class RunProgress:
    """The pipeline observer behind the mapping progress: frames tracked (of ``total``),
    keyframes made and mapped, and the real-time factor (sensor time / wall time)."""

    def __init__(self, total: Optional[int], options: ProgressOptions = ProgressOptions(),
                 stream: Optional[TextIO] = None, terminal: Optional[bool] = None) -> None:
        self.progress = Progress(total, "mapping", "frame", options.interval_s, stream=stream,
                                 terminal=terminal, enabled=options.enabled)
        self.keyframes = 0
        self.mapped = 0
        self._first_ns: Optional[int] = None
        self._t0 = time.perf_counter()

    def on_tracked(self, result) -> None:
        if self._first_ns is None:
            self._first_ns = int(result.timestamp_ns)
            self._t0 = time.perf_counter()
        self.keyframes += len(result.keyframes())
        sensor_s = (int(result.timestamp_ns) - self._first_ns) * 1e-9
        wall_s = time.perf_counter() - self._t0
        self.progress.update(1, keyframes=self.keyframes, mapped=self.mapped,
                             **({"x real time": round(sensor_s / wall_s, 3)} if wall_s > 0 else {}))

    def on_depth(self, keyframe, prediction) -> None:
        self.mapped += 1
        self.progress.update(0, mapped=self.mapped)  # mapping goes on after the last frame

    def on_mesh(self, mesh) -> None:
        pass

    def close(self) -> None:
        self.progress.stats.update(keyframes=self.keyframes, mapped=self.mapped)  # mapping ends after tracking
        self.progress.close()
