"""Progress: a tqdm bar on a terminal, sparse log lines elsewhere; the run observer's numbers."""
import io
import logging
import time

import numpy as np

from smapkit.progress import Progress, ProgressOptions, RunProgress, track
from smapkit.types import Keyframe, Observations, PinholeCamera, TrackingResult


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


def test_off_a_terminal_one_line_per_interval_and_a_final_line(caplog):
    stream = io.StringIO()
    with caplog.at_level(logging.INFO, logger="smapkit.progress"):
        p = Progress(total=100, desc="rendering", unit="frame", interval_s=0.05, stream=stream)
        for i in range(100):
            p.update(loss=1.0 / (i + 1))
            if i in (10, 60):
                time.sleep(0.06)
        p.close()
    assert stream.getvalue() == ""  # no bar off a terminal
    assert 2 <= len(p.lines) <= 4   # after the two pauses, and the final one, not one per step
    assert p.lines[-1].startswith("rendering: 100/100 frames (100%), 0.01 loss")
    assert "frames/s" in p.lines[-1] and "elapsed" in p.lines[-1]
    assert "ETA" in p.lines[0]
    assert [r.getMessage() for r in caplog.records] == p.lines


def test_on_a_terminal_a_tqdm_bar():
    stream = FakeTerminal()
    p = Progress(total=20, desc="training", unit="step", stream=stream)
    assert p.on_terminal
    for _ in range(20):
        p.update(loss=0.5)
    p.close()
    text = stream.getvalue()
    assert "training" in text and "20/20" in text and not p.lines


def test_disabled_and_track():
    p = Progress(total=3, enabled=False, interval_s=0)
    p.update()
    p.close()
    assert p.count == 0 and not p.lines
    assert list(track(range(5), desc="x", interval_s=0)) == list(range(5))


def test_run_progress_counts_frames_keyframes_and_real_time_factor():
    rp = RunProgress(total=50, options=ProgressOptions(interval_s=1e9), stream=io.StringIO())
    camera = PinholeCamera(4, 4, 2.0, 2.0, 1.5, 1.5)
    for i in range(50):
        keyframe = Keyframe(i, i, i * 50_000_000, np.zeros((4, 4), np.uint8), camera, np.eye(4),
                            Observations.empty()) if i % 5 == 0 else None
        rp.on_tracked(TrackingResult(i, i * 50_000_000, np.eye(4), True, keyframe))
        if keyframe is not None and i < 40:
            rp.on_depth(keyframe, None)
    rp.close()
    assert rp.progress.count == 50 and rp.keyframes == 10 and rp.mapped == 8
    line = rp.progress.lines[-1]
    assert line.startswith("mapping: 50/50 frames (100%), 10 keyframes, 8 mapped") and "x real time" in line
