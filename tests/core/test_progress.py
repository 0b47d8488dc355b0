"""Progress: a tqdm bar on a terminal, sparse log lines elsewhere; the run observer's numbers."""
import io
import logging
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from smapkit.core.progress import Progress, ProgressOptions, RunProgress, track
from smapkit.core.types import Keyframe, Observations, PinholeCamera, TrackingResult

ROOT = Path(__file__).resolve().parents[2]


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


def test_off_a_terminal_one_line_per_interval_and_a_final_line(caplog):
    stream = io.StringIO()
    with caplog.at_level(logging.INFO, logger="smapkit.core.progress"):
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


def test_a_resumed_count_is_left_out_of_the_rate_and_the_eta():
    p = Progress(total=10, desc="training", unit="step", initial=6, interval_s=1e9, stream=io.StringIO())
    p.update(2)
    line = p.line(now=p._t0 + 1.0)  # 2 steps in this run's first second, not 8
    assert line.startswith("training: 8/10 steps (80%)") and "2 steps/s" in line and "ETA 1s" in line
    p.close()
    assert p.lines[-1].startswith("training: 8/10 steps (80%)") and "elapsed" not in p.lines[-1]


def test_a_benchmark_loop_shows_its_lines_in_a_script_that_logs_only_warnings():
    script = ("import logging, sys; sys.path.insert(0, 'benchmarks'); logging.basicConfig(level=logging.WARNING)\n"
              "import bench_common\n"
              "for _ in bench_common.track(range(3), 'tables'): pass\n")
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "tables: 3/3 runs (100%)" in out.stderr


def test_the_training_export_and_the_training_loop_report_progress(tmp_path, caplog):
    from smapkit.training.config import compose_train_config
    from smapkit.training.loop import train
    from smapkit.world.training import TrainingConfig, write_training_set

    with caplog.at_level(logging.INFO, logger="smapkit.core.progress"):
        write_training_set(tmp_path / "set", TrainingConfig(scenes=1, frames_per_scene=12, width=64, height=48, seed=3),
                           progress=ProgressOptions(interval_s=0))
        train(compose_train_config([
            "+model=completion", f"data.train={tmp_path / 'set'}", "data.val=", "data.height=48", "data.width=64",
            "data.num_sources=2", "data.workers=0", "train.steps=2", "train.batch_size=1", "train.threads=1",
            "train.warmup_steps=1", "progress.interval_s=0", f"train.out_dir={tmp_path / 'out'}"]), tmp_path / "out")
    lines = [r.getMessage() for r in caplog.records if r.name == "smapkit.core.progress"]
    assert any(line.startswith("training set: 1/1 scenes (100%)") and "frames/s" in line for line in lines)
    steps = [line for line in lines if line.startswith("training completion: ")]
    assert steps[0].startswith("training completion: 1/2 steps (50%)") and "loss" in steps[0] and "ETA" in steps[0]
    assert steps[-1].startswith("training completion: 2/2 steps (100%)")


def test_the_final_line_is_not_written_twice():
    p = Progress(total=2, desc="tables", unit="run", interval_s=0, stream=io.StringIO())
    p.update()
    p.update()  # its line is the final one already
    p.close()
    assert [line.split(", ")[0] for line in p.lines] == ["tables: 1/2 runs (50%)", "tables: 2/2 runs (100%)"]
