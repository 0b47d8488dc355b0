import threading
import time

import numpy as np
import pytest

from smapkit.core.errors import DataError
from smapkit.mapping.pipeline import Pipeline
from smapkit.mapping.read_ahead import ReadAhead
from smapkit.testing import SmallSequenceReplay, build


def test_frames_come_out_in_order_and_the_reader_stays_at_most_ahead_in_front():
    produced = []

    def frames():
        for i in range(20):
            produced.append(i)
            yield i

    reader = ReadAhead(frames(), ahead=2)
    got = []
    for item in reader:
        time.sleep(0.01)                     # a slow consumer: the reader waits for room
        # taken + queued (2) + the one the reader holds while it waits for room
        assert len(produced) <= len(got) + 1 + 3
        got.append(item)
    assert got == list(range(20))
    assert not reader.reading


def test_an_error_of_the_dataset_is_raised_after_the_frames_before_it():
    def frames():
        yield from range(3)
        raise DataError("frames.csv", "timestamp is not a number", line=5)

    got = []
    with pytest.raises(DataError, match="frames.csv:5"):
        for item in ReadAhead(frames(), ahead=4):
            got.append(item)
    assert got == [0, 1, 2]


def test_stopping_early_stops_the_reading_thread():
    def endless():
        i = 0
        while True:
            yield i
            i += 1

    reader = ReadAhead(endless(), ahead=2)
    for item in reader:
        if item == 5:
            break
    # the iteration's end closes the reader (the generator is finalised on break)
    deadline = time.monotonic() + 5
    while reader.reading and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not reader.reading
    assert not [t for t in threading.enumerate() if t.name == "smapkit-reader"]


def test_ahead_must_be_positive():
    with pytest.raises(ValueError, match="ahead"):
        ReadAhead([], ahead=0)


def _run(read_ahead, **kw):
    return Pipeline(SmallSequenceReplay(40), build("tracker", "groundtruth"), build("keyframes", "penalty"),
                    build("completer", "interp"), build("mvs", "planesweep"), build("fuser", "open3d"),
                    parallel=True, queue_size=2, read_ahead=read_ahead, **kw).run()


def test_a_run_reading_ahead_maps_what_a_run_reading_inline_maps():
    inline, ahead = _run(0), _run(3)
    assert inline.frames == ahead.frames == 40
    np.testing.assert_array_equal(np.stack(inline.world_T_cam), np.stack(ahead.world_T_cam))
    assert [m.keyframe.timestamp_ns for m in inline.mapped] == [m.keyframe.timestamp_ns for m in ahead.mapped]
    for a, b in zip(inline.mapped, ahead.mapped):
        np.testing.assert_array_equal(a.prediction.depth, b.prediction.depth)


def test_max_frames_stops_a_run_reading_ahead():
    res = _run(3, max_frames=12)
    assert res.frames == 12
    assert not [t for t in threading.enumerate() if t.name == "smapkit-reader"]


def test_a_negative_read_ahead_is_one_clear_error():
    from smapkit.core.errors import SmapkitError
    with pytest.raises(SmapkitError, match="pipeline.read_ahead"):
        _run(-1)
