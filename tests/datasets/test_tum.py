"""TUM RGB-D loader on a small synthetic sequence folder."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from smapkit.datasets.tum import TUM_INTRINSICS, TumConfig, TumDataset
from smapkit.core.errors import DataError

T0 = 1305031102.0


def make_tum(root: Path, frames: int = 5, depth_m: float = 2.0, depth_factor: float = 5000.0,
             size=(640, 480)) -> Path:
    """rgb every 1/30 s, depth 5 ms later, ground truth at 100 Hz moving 1 m/s along x."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rng = np.random.default_rng(0)
    rgb, depth = ["# color images", "# timestamp filename"], ["# depth maps"]
    for i in range(frames):
        t = T0 + i / 30.0
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), rng.integers(0, 255, (size[1], size[0], 3), np.uint8))
        cv2.imwrite(str(root / "depth" / f"{t + 0.005:.6f}.png"),
                    np.full((size[1], size[0]), round(depth_m * depth_factor), np.uint16))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth.append(f"{t + 0.005:.6f} depth/{t + 0.005:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(depth) + "\n")
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(int(frames / 30 * 100) + 5):
        gt.append(f"{T0 - 0.02 + k * 0.01:.4f} {(-0.02 + k * 0.01):.4f} 0 1.5 0 0 0 1")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    (root / "accelerometer.txt").write_text(
        "# accelerometer data\n" + "\n".join(f"{T0 + k * 0.01:.4f} 0.1 -9.8 0.2" for k in range(20)) + "\n")
    return root


def test_reads_frames_depth_and_groundtruth(tmp_path):
    root = make_tum(tmp_path / "rgbd_dataset_freiburg1_xyz")
    ds = TumDataset(TumConfig(path=str(root)))
    assert len(ds) == 5 and ds.skipped == {}
    fx, fy, cx, cy, d = TUM_INTRINSICS["fr1"]
    cam = ds.rig.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (517.3, 516.5, 318.6, 255.3) and cam.distortion == ()
    assert d == (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    frames = list(ds)
    assert frames[2].timestamp_ns == 1305031102066667000      # seconds -> exact ns (6 decimals)
    assert frames[0].image.shape == (480, 640, 3)
    depth = frames[0].gt_depth
    valid = depth[depth > 0]
    assert valid.size > 0.8 * depth.size                      # undistorted, nearest: mostly kept
    assert np.allclose(valid, 2.0)                            # 10000 / 5000
    # ground truth interpolated at the rgb time: x = t - T0
    for f in frames:
        assert f.gt_world_T_cam[0, 3] == pytest.approx((f.timestamp_ns * 1e-9 - T0), abs=1e-6)
    assert all(f.imu == () for f in frames)                   # no gyroscope in a Kinect
    times, accel = ds.accelerometer()
    assert len(times) == 20 and np.allclose(accel[0], [0.1, -9.8, 0.2])


def test_intrinsics_choice(tmp_path):
    root = make_tum(tmp_path / "rgbd_dataset_freiburg3_x", frames=2)
    assert TumDataset(TumConfig(path=str(root))).rig.camera.fx == 535.4
    ros = TumDataset(TumConfig(path=str(root), intrinsics="ros")).rig.camera
    assert (ros.fx, ros.fy, ros.cx, ros.cy) == (525.0, 525.0, 319.5, 239.5)
    custom = TumDataset(TumConfig(path=str(root), intrinsics="custom", fx=500, fy=501, cx=320, cy=240))
    assert custom.rig.camera.fy == 501
    with pytest.raises(DataError, match="needs fx"):
        TumDataset(TumConfig(path=str(root), intrinsics="custom"))
    with pytest.raises(DataError, match="unknown intrinsics"):
        TumDataset(TumConfig(path=str(root), intrinsics="fr9"))
    raw = TumDataset(TumConfig(path=str(make_tum(tmp_path / "fr2seq", frames=2)), undistort=False))
    assert raw.rig.camera.fx == 520.9 and raw.rig.camera.distortion[0] == 0.2312


def test_unmatched_depth_is_counted(tmp_path):
    root = make_tum(tmp_path / "freiburg1", frames=4)
    lines = (root / "depth.txt").read_text().splitlines()
    (root / "depth.txt").write_text("\n".join(lines[:-1]) + "\n")   # the last frame loses its depth
    ds = TumDataset(TumConfig(path=str(root), max_time_diff_s=0.01))
    frames = list(ds)
    assert len(frames) == 4 and frames[-1].gt_depth is None and frames[0].gt_depth is not None
    assert ds.skipped == {"no depth within 0.01 s (frame kept without depth)": 1}


def test_depth_scale_mismatch_is_refused(tmp_path):
    # millimetres of a 0.4 m scene read as 1/5000 m give 8 cm: implausible
    root = make_tum(tmp_path / "freiburg1", frames=2, depth_m=0.4, depth_factor=1000.0)
    with pytest.raises(DataError, match="implausible"):
        TumDataset(TumConfig(path=str(root)))


def test_missing_files(tmp_path):
    with pytest.raises(DataError, match="rgb.txt"):
        TumDataset(TumConfig(path=str(tmp_path)))
    root = make_tum(tmp_path / "freiburg1", frames=3)
    (root / "rgb" / sorted(p.name for p in (root / "rgb").iterdir())[1]).unlink()
    ds = TumDataset(TumConfig(path=str(root)))
    assert len(ds) == 2 and ds.skipped == {"image listed but missing (frame skipped)": 1}


def test_bad_groundtruth_rows(tmp_path):
    root = make_tum(tmp_path / "freiburg1", frames=2)
    lines = (root / "groundtruth.txt").read_text().splitlines()
    lines[3] = lines[3].split()[0] + " nan 0 1.5 0 0 0 1"
    (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    assert TumDataset(TumConfig(path=str(root))).skipped == {"NaN/inf row in groundtruth.txt": 1}
    lines[3], lines[5] = lines[5], lines[3]
    (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="groundtruth.txt:5: timestamp .* is earlier"):
        TumDataset(TumConfig(path=str(root)))


def test_groundtruth_quaternions_are_normalised_or_refused(tmp_path):
    from smapkit.mapping.policy import is_rigid

    root = make_tum(tmp_path / "rgbd_dataset_freiburg1_xyz")
    lines = (root / "groundtruth.txt").read_text().splitlines()
    lines = [line.replace(" 0 0 0 1", " 0.0002 0 0 1.0002") if not line.startswith("#") else line
             for line in lines]                              # 4 decimals: |q| off 1 by 2e-4
    (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    ds = TumDataset(TumConfig(path=str(root)))
    assert all(is_rigid(r.gt_world_T_cam, atol=1e-9) for r in ds.records)
    lines[4] = lines[4].replace(" 0.0002 0 0 1.0002", " 0 0 0 2")      # not a unit quaternion
    (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"groundtruth.txt:5: .*quaternion"):
        TumDataset(TumConfig(path=str(root)))


def test_depth_maps_read_on_demand_match_the_stream(tmp_path):
    from smapkit.testing import check_depth_on_demand

    check_depth_on_demand(TumDataset(TumConfig(path=str(make_tum(tmp_path / "fr", frames=3)))))
