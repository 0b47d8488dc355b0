"""pipeline.tracker_process: the tracker in a child process gives the in-process run, and its
errors reach the pipeline as they would in-process."""
import numpy as np
import pytest

from smapkit.core.capabilities import FlushingTracker, PluginStats, StageTiming
from smapkit.core.interfaces import KeyframeMap
from smapkit.core.registry import default_registry
from smapkit.mapping.pipeline import Pipeline
from smapkit.mapping.tracker_process import process_tracker
from smapkit.testing import SmallSequenceReplay, build


def _in_a_process(name: str):
    spec = default_registry().get("tracker", name)
    return process_tracker(name, spec.config(), build("tracker", name), opencv_threads=1)


def _run(tracker, parallel=False):
    return Pipeline(SmallSequenceReplay(30), tracker, build("keyframes", "penalty"), build("completer", "interp"),
                    build("mvs", "planesweep"), build("fuser", "open3d"), parallel=parallel, queue_size=2,
                    read_ahead=2).run()


@pytest.mark.parametrize("parallel", [False, True])   # in parallel mode frames are sent ahead
def test_the_tracker_in_its_own_process_gives_the_same_run(parallel):
    here, there = _run(build("tracker", "groundtruth"), parallel), _run(_in_a_process("groundtruth"), parallel)
    assert there.frames == here.frames == 30
    np.testing.assert_array_equal(np.stack(there.world_T_cam), np.stack(here.world_T_cam))
    assert [m.keyframe.keyframe_id for m in there.mapped] == [m.keyframe.keyframe_id for m in here.mapped]
    assert len(here.mapped) >= 2
    for a, b in zip(here.mapped, there.mapped):          # the map the selector saw was the same
        assert (a.source_ids, a.keyframe.frame_index) == (b.source_ids, b.keyframe.frame_index)
        np.testing.assert_array_equal(a.prediction.depth, b.prediction.depth)
    # a keyframe posed with its frame counts as such, though the next frame was already sent
    assert len(there.latency_s) == len(here.latency_s) == len(here.mapped)


def test_the_stand_in_declares_what_the_plugin_has_and_raises_what_it_raises():
    plain = _in_a_process("groundtruth")
    assert plain.reads_ground_truth and not isinstance(plain, (FlushingTracker, PluginStats, StageTiming))
    vio = _in_a_process("gtsam_vio")
    assert isinstance(vio, FlushingTracker) and isinstance(vio, PluginStats) and isinstance(vio, StageTiming)
    assert vio.recovers_frames == build("tracker", "gtsam_vio").recovers_frames and not vio.reads_ground_truth
    replay = SmallSequenceReplay(3)
    kmap = KeyframeMap()
    plain.start(replay.rig, kmap)
    try:
        with pytest.raises(AttributeError):      # raised in the child, the same type here
            plain.track(None)
        result = plain.track(replay.frames[0])   # the child goes on after an error
        assert result.frame_index == replay.frames[0].index and len(kmap) == 1
    finally:
        plain.finish()
    assert plain.stats is None and plain._process is None


def test_auto_runs_a_tracker_in_a_process_when_it_declares_own_process():
    from smapkit.core.errors import SmapkitError
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import _tracker_process

    vio, oracle = build("tracker", "gtsam_vio"), build("tracker", "groundtruth")
    auto = compose_config([])
    assert auto.pipeline.tracker_process == "auto" and vio.own_process and not oracle.own_process
    assert _tracker_process(auto, vio) and not _tracker_process(auto, oracle)
    assert _tracker_process(compose_config(["pipeline.tracker_process=true"]), oracle)
    assert not _tracker_process(compose_config(["pipeline.tracker_process=false"]), vio)
    with pytest.raises(SmapkitError, match="pipeline.tracker_process must be auto, true or false"):
        _tracker_process(compose_config(["pipeline.tracker_process=sometimes"]), vio)


def test_the_childs_map_changes_replayed_give_the_same_map():
    from smapkit.mapping.tracker_process import _RecordingMap, apply_changes
    from smapkit.testing import tracked_map

    source, ids = tracked_map(30)
    child, parent = _RecordingMap(), KeyframeMap()
    for kid in ids:
        child.add(source.get(kid))
    moved = source.get(ids[1]).world_T_cam.copy()
    moved[:3, 3] += 0.05
    child.update_pose(ids[1], moved)                      # a refinement
    child.set_covisibility(ids[0], ids[-1], 7)
    apply_changes(parent, child.take())
    assert child.take() == [] and parent.ids() == ids
    assert child.get(ids[0]).image is None and parent.get(ids[0]).image is not None   # the child keeps no images
    np.testing.assert_array_equal(parent.get(ids[1]).world_T_cam, moved)
    for kid in ids:
        assert parent.covisibility(kid) == child.covisibility(kid)


def test_a_frame_sent_ahead_is_answered_in_order_and_an_unanswered_one_is_dropped_at_the_end():
    tracker = _in_a_process("groundtruth")
    replay = SmallSequenceReplay(4)
    frames = replay.frames
    kmap = KeyframeMap()
    tracker.start(replay.rig, kmap)
    try:
        assert tracker.send_ahead(frames[0]) and tracker.send_ahead(frames[1])
        assert not tracker.send_ahead(frames[2])             # two unanswered at most
        assert tracker.track(frames[0]).frame_index == frames[0].index
        assert tracker.track(frames[1]).frame_index == frames[1].index
        assert tracker.send_ahead(frames[2])
        # a frame not sent ahead: the unanswered reply (frame 2) is received first, then this one
        assert tracker.track(frames[3]).frame_index == frames[3].index
        assert not tracker._in_flight
        assert tracker.send_ahead(frames[2])                 # left unanswered: finish receives it
    finally:
        tracker.finish()
    assert tracker._process is None and not tracker._in_flight
