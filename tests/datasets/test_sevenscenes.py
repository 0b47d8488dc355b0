"""7-Scenes loader on a small seq-XX folder."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from smapkit.datasets.sevenscenes import SevenScenesConfig, SevenScenesDataset
from smapkit.errors import DataError


def make_sequence(seq: Path, frames: int = 4) -> Path:
    seq.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for n in range(frames):
        stem = seq / f"frame-{n:06d}"
        cv2.imwrite(f"{stem}.color.png", rng.integers(0, 255, (480, 640, 3), np.uint8))
        depth = np.full((480, 640), 1500, np.uint16)
        depth[:, :100] = 65535                                  # 7-Scenes' "no depth"
        cv2.imwrite(f"{stem}.depth.png", depth)
        pose = np.eye(4)
        pose[2, 3] = 0.05 * n
        np.savetxt(f"{stem}.pose.txt", pose, fmt="%.6e", delimiter="\t")
    return seq


def test_reads_a_sequence(tmp_path):
    make_sequence(tmp_path / "chess" / "seq-01")
    ds = SevenScenesDataset(SevenScenesConfig(path=str(tmp_path / "chess"), sequence="seq-01"))
    cam = ds.rig.camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 585, 585, 320, 240)
    frames = list(ds)
    assert len(frames) == 4 and ds.skipped == {}
    d = frames[0].gt_depth
    assert (d[:, :100] == 0).all() and d[0, 200] == pytest.approx(1.5)
    assert frames[2].gt_world_T_cam[2, 3] == pytest.approx(0.1)
    assert frames[3].timestamp_ns == 100_000_000
    # the sequence folder itself works as the path too
    assert len(SevenScenesDataset(SevenScenesConfig(path=str(tmp_path / "chess" / "seq-01")))) == 4


def test_scene_folder_without_sequence_lists_the_sequences(tmp_path):
    make_sequence(tmp_path / "chess" / "seq-01", frames=1)
    make_sequence(tmp_path / "chess" / "seq-02", frames=1)
    with pytest.raises(DataError, match="seq-01, seq-02"):
        SevenScenesDataset(SevenScenesConfig(path=str(tmp_path / "chess")))


def test_missing_pose_and_image(tmp_path):
    seq = make_sequence(tmp_path / "seq-01")
    (seq / "frame-000001.pose.txt").unlink()
    (seq / "frame-000002.pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(DataError, match="frame-000002.pose.txt: 4x4 pose must hold"):
        SevenScenesDataset(SevenScenesConfig(path=str(seq)))
    (seq / "frame-000002.pose.txt").unlink()
    ds = SevenScenesDataset(SevenScenesConfig(path=str(seq)))
    assert len(ds) == 2 and ds.skipped == {"pose missing or invalid (frame skipped)": 2}
