"""Where the tracker's time goes frame by frame: its steady per-frame cost against its stalls.

    python benchmarks/tracker_stalls.py --sequences 0e,1e,1m,2e,2m --rows shipped,serial_start

In the full system ``tracker=gtsam_vio`` is the critical path (the tracking loop waits for
each frame's pose; docs/architecture.md, "Tracker process"). This script runs the shipped
tracker alone, in this process on one thread, over the frames of each sequence (read
beforehand, without their ground truth, as the pipeline hands them over) and times every
``track`` call. Frames are grouped by what the tracker did there, read from its log: before
its visual-inertial start, the start itself (the frame where the window's scale search and
solve run), each history refinement (``tracker.refine_after_s``), and the rest (KLT, the
sliding window at keyframes). Per sequence: the tracker's real-time factor alone, the
milliseconds of each stall, the share of the wall time they take, and the real-time factor
the rest alone would give. Rows (``ROWS``): the shipped tracker, and variants of its config.
"""
from __future__ import annotations

import argparse
import logging
import re
import time
from pathlib import Path

import numpy as np

from bench_common import RESULTS, add_report_options, markdown_table, progress, report_markdown, report_meta, \
    rewrite_report, write_results
from vio_mapping import sequence_overrides

TRACKER_LOG = "smapkit_plugins.trackers.gtsam_vio.tracker"
ROWS = {"shipped": {}, "serial_start": {"init_parallel": False}}
"""Tracker settings per row (``GtsamVioConfig`` fields): ``serial_start`` solves the start's
window in this process alone (``tracker.init_parallel=false``)."""
EVENTS = {"start": re.compile(r"moving initialisation at frame (\d+)|static initialisation at frame (\d+)"),
          "refinement": re.compile(r"history refinement \d+ at frame (\d+)")}


class _Events(logging.Handler):
    """The frames of the tracker's start and refinements, from its log lines."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.frames: dict[int, str] = {}

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if "(visual start)" in text:     # the up-to-scale visual start is not the start
            return
        for kind, pattern in EVENTS.items():
            found = pattern.search(text)
            if found:
                index = int(next(g for g in found.groups() if g is not None))
                self.frames.setdefault(index, kind)


def time_tracker(name: str, settings: dict | None = None, duration_s: float | None = None) -> dict:
    """``gtsam_vio`` (the shipped config with ``settings``) over sequence ``name``; per-frame
    wall times and the events."""
    from dataclasses import replace

    from smapkit.core.capabilities import without_ground_truth
    from smapkit.core.interfaces import KeyframeMap
    from smapkit.core.registry import default_registry
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import build_dataset

    overrides = sequence_overrides(name) + ([f"dataset.duration_s={duration_s}"] if duration_s else [])
    dataset = build_dataset(compose_config(overrides))
    frames = [without_ground_truth(f) for f in dataset]
    registry = default_registry()
    tracker = registry.build("tracker", "gtsam_vio", replace(registry.get("tracker", "gtsam_vio").config(),
                                                              **(settings or {})))
    events = _Events()
    logger = logging.getLogger(TRACKER_LOG)
    logger.addHandler(events)
    level = logger.level
    logger.setLevel(logging.INFO)
    try:
        tracker.start(dataset.rig, KeyframeMap())
        wall_ms = []
        for frame in frames:
            t0 = time.perf_counter()
            tracker.track(frame)
            wall_ms.append(1e3 * (time.perf_counter() - t0))
        tracker.finish()
        forked = tracker.stats().get("init_solves_forked", 0)
    finally:
        logger.removeHandler(events)
        logger.setLevel(level)
    duration_s = (frames[-1].timestamp_ns - frames[0].timestamp_ns) * 1e-9 + float(np.median(
        np.diff([f.timestamp_ns for f in frames]))) * 1e-9
    return {"frames": len(frames), "duration_s": round(duration_s, 2), "wall_ms": [round(w, 2) for w in wall_ms],
            "events": {str(k): v for k, v in sorted(events.frames.items())}, "forked_solves": forked}


def summary(run: dict) -> dict:
    """The report's numbers of one :func:`time_tracker` run."""
    wall = np.asarray(run["wall_ms"])
    events = {int(k): v for k, v in run["events"].items()}
    start = min((i for i, v in events.items() if v == "start"), default=None)
    stalls = {i: float(wall[i]) for i in events}
    before = wall[:start] if start is not None else wall
    rest = np.delete(wall, list(events) + (list(range(start)) if start is not None else []))
    total_s = wall.sum() / 1e3
    stall_s = sum(stalls.values()) / 1e3
    return {"frames": run["frames"], "duration_s": run["duration_s"], "wall_s": round(total_s, 2),
            "realtime_factor": round(run["duration_s"] / total_s, 3),
            "before_start_ms_per_frame": round(float(before.mean()), 1) if before.size else None,
            "start_at_frame": start, "start_ms": round(stalls[start]) if start is not None else None,
            "forked_solves": run.get("forked_solves", 0),
            "refinements_ms": [round(stalls[i]) for i, v in sorted(events.items()) if v == "refinement"],
            "tracking_ms_per_frame": round(float(rest.mean()), 1) if rest.size else None,
            "tracking_p95_ms": round(float(np.percentile(rest, 95)), 1) if rest.size else None,
            "stall_share": round(stall_s / total_s, 3),
            "realtime_factor_without_stalls": round(run["duration_s"] / max(total_s - stall_s, 1e-9), 3)}


COLUMNS = ["row", "sequence", "frames", "duration_s", "wall_s", "realtime_factor", "before_start_ms_per_frame",
           "start_at_frame", "start_ms", "forked_solves", "refinements_ms", "tracking_ms_per_frame", "tracking_p95_ms", "stall_share",
           "realtime_factor_without_stalls"]


def render(result: dict) -> str:
    rows = []
    for row, runs in result["runs"].items():
        for name, run in runs.items():
            rows.append([row, name, *(summary(run)[c] for c in COLUMNS[2:])])
    how = ("Rows: " + "; ".join(f"{r}: {ROWS[r] or 'the shipped config'}" for r in result["runs"] if r in ROWS)
           + ". Each sequence: `tracker=gtsam_vio`, alone in the benchmark's process (one thread), every frame "
           "read beforehand without its ground truth; milliseconds are the wall time of each `track` call. "
           "`start_ms`: the frame of the visual-inertial start; `refinements_ms`: the frames of the history "
           "refinements; tracking: the other frames after the start. `stall_share`: the start and the refinements "
           "as a share of the tracker's wall time.")
    return report_markdown("The tracker's stalls", result, how, markdown_table(COLUMNS, rows), result.get("note", ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", default="0e,1e,1m,2e,2m", help="seed + e / m / d (0e: the default sequence)")
    ap.add_argument("--duration", type=float, default=None, help="seconds per sequence (default: the dataset's 15)")
    ap.add_argument("--rows", default="shipped", help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--name", default="tracker_stalls")
    add_report_options(ap, "tracker_stalls")
    a = ap.parse_args(argv)
    if a.summarise:
        rewrite_report(a.summarise, a.out, a.name, a.note, render)
        return 0
    names = [s for s in a.sequences.split(",") if s]
    rows = [r for r in a.rows.split(",") if r]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        raise SystemExit(f"unknown rows {unknown}; choose from {', '.join(ROWS)}")
    runs: dict[str, dict] = {r: {} for r in rows}
    with progress(len(names) * len(rows), "runs") as shown:
        for name in names:               # rows side by side, sequence by sequence
            for row in rows:
                runs[row][name] = time_tracker(name, ROWS[row], a.duration)
                shown.update()
    result = {**report_meta(a.note), "sequences": names, "rows": rows, "duration_s": a.duration, "runs": runs,
              "note": a.note}
    write_results(a.out, a.name, result, render(result))
    print(f"wrote {a.out / a.name}.json/.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
