"""gtsam_vio's start solved partly in a forked copy of its process (``tracker.init_parallel``):
the same solves, so the same start and the same poses as one process."""
import dataclasses

import numpy as np

from smapkit.core.interfaces import KeyframeMap
from smapkit.core.types import per_frame
from smapkit.mapping.tracker_process import process_tracker
from smapkit.testing import small_sequence
from smapkit_plugins.trackers.gtsam_vio.forked import ForkedSolves, can_fork
from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioConfig, GtsamVioTracker

START_2S = GtsamVioConfig(init_min_span_s=2.0, init_keyframes=10, refine_after_s=[])


def _square(x):
    return {"x": x, "squared": np.float64(x) ** 2}


def _fails(x):
    raise RuntimeError("indeterminate system")


def test_the_forked_copy_returns_what_the_function_returns_here_or_none_when_it_raises():
    pending = ForkedSolves(_square, [1.5, 2.0, 3.0])
    here = [_square(x) for x in pending.items]
    assert pending.results() == here
    assert ForkedSolves(_fails, [1.0]).results() is None
    assert ForkedSolves(_square, []).results() == []


def _poses(tracker, frames, rig):
    tracker.start(rig, KeyframeMap())
    results = [tracker.track(f) for f in frames]
    results += list(tracker.flush())
    tracker.finish()
    final = per_frame(results)
    return np.stack([r.world_T_cam for r in final]), np.array([r.ok for r in final]), tracker.stats()


def test_a_start_solved_in_two_processes_is_the_start_one_process_makes():
    frames, ds = small_sequence(width=320, height=240, duration_s=6.0)
    serial = dataclasses.replace(START_2S, init_parallel=False)
    one, ok_one, stats_one = _poses(GtsamVioTracker(serial), frames, ds.rig)
    # the tracker's own process runs one Python thread, so it forks there
    two, ok_two, stats_two = _poses(process_tracker("gtsam_vio", START_2S, GtsamVioTracker(START_2S)), frames, ds.rig)
    assert stats_one["moving_initialisations"] == stats_two["moving_initialisations"] == 1
    assert stats_one.get("init_solves_forked", 0) == 0 and stats_two["init_solves_forked"] >= 3
    assert stats_two["initialised_at_frame"] == stats_one["initialised_at_frame"]
    np.testing.assert_array_equal(ok_two, ok_one)
    np.testing.assert_array_equal(two, one)


def test_it_never_forks_beside_another_python_thread():
    import threading

    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    try:
        assert not can_fork()       # a lock held there (logging, a queue) would be held forever in the copy
    finally:
        stop.set()
        other.join()
