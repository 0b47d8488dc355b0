"""benchmarks/tracker_stalls.py: frames grouped by what the tracker did there, and its log read."""
import logging

import pytest


def test_the_summary_separates_the_start_and_the_refinements_from_tracking(load_script):
    ts = load_script("tracker_stalls")
    wall = [5.0] * 10 + [2000.0] + [40.0] * 9 + [1500.0] + [40.0] * 9    # 30 frames, start at 10, refinement at 20
    s = ts.summary({"frames": 30, "duration_s": 1.5, "wall_ms": wall, "events": {"10": "start", "20": "refinement"}})
    assert s["start_at_frame"] == 10 and s["start_ms"] == 2000 and s["refinements_ms"] == [1500]
    assert s["before_start_ms_per_frame"] == pytest.approx(5.0)
    assert s["tracking_ms_per_frame"] == pytest.approx(40.0)          # the stalls are not in it
    total = sum(wall) / 1e3
    assert s["wall_s"] == pytest.approx(total, abs=0.01) and s["realtime_factor"] == pytest.approx(1.5 / total, abs=1e-3)
    assert s["stall_share"] == pytest.approx(3.5 / total, abs=1e-3)
    assert s["realtime_factor_without_stalls"] == pytest.approx(1.5 / (total - 3.5), abs=1e-3)


def test_the_events_are_read_from_the_trackers_log_lines_not_the_visual_start(load_script):
    ts = load_script("tracker_stalls")
    events = ts._Events()
    log = logging.getLogger("test_tracker_stalls")
    log.addHandler(events)
    log.setLevel(logging.INFO)
    try:
        log.info("tracker=%s (visual start): moving initialisation at frame %d over 11 keyframes", "gtsam_vio", 21)
        log.info("tracker=%s: moving initialisation at frame %d over 18 keyframes (285 landmarks)", "gtsam_vio", 82)
        log.info("tracker=gtsam_vio: history refinement 1 at frame 143 over 37 keyframes, 437 landmarks")
        log.info("tracker=gtsam_vio: static initialisation at frame 7 (gyro bias [0 0 0] rad/s)")
    finally:
        log.removeHandler(events)
    assert events.frames == {82: "start", 143: "refinement", 7: "start"}


def test_every_row_sets_fields_the_tracker_has(load_script):
    import dataclasses

    from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioConfig

    ts = load_script("tracker_stalls")
    fields = {f.name for f in dataclasses.fields(GtsamVioConfig)}
    assert ts.ROWS["shipped"] == {} and all(set(settings) <= fields for settings in ts.ROWS.values())
