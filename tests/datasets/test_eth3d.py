"""ETH3D SLAM loader on a small sequence folder."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from smapkit.datasets.eth3d import Eth3dConfig, Eth3dDataset
from smapkit.core.errors import DataError

T0 = 3476.321


def make_eth3d(root: Path, frames: int = 4, imu_header: str = "", accel_first: bool = False) -> Path:
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    (root / "calibration.txt").write_text("726.28 726.28 354.65 186.46\n")
    rng = np.random.default_rng(0)
    rgb, depth, gt = [], [], ["# timestamp tx ty tz qx qy qz qw"]
    for i in range(frames):
        t = T0 + i * 0.04
        name = f"{t:.6f}.png"
        cv2.imwrite(str(root / "rgb" / name), rng.integers(0, 255, (46, 74, 3), np.uint8))
        cv2.imwrite(str(root / "depth" / name), np.full((46, 74), 7500, np.uint16))   # 1.5 m
        rgb.append(f"{t:.6f} rgb/{name}")
        depth.append(f"{t:.6f} depth/{name}")
        gt.append(f"{t:.6f} {i * 0.1} 0 0 0 0 0 1")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(depth) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    rows = [imu_header] if imu_header else []
    for k in range(int(frames * 0.04 * 250) + 1):
        g, a = "0.01 -0.02 0.03", "0.3 -9.7 0.5"
        rows.append(f"{T0 + k * 0.004:.6f} " + (f"{a} {g}" if accel_first else f"{g} {a}"))
    (root / "imu.txt").write_text("\n".join(rows) + "\n")
    return root


def test_reads_calibration_depth_groundtruth_and_imu(tmp_path):
    ds = Eth3dDataset(Eth3dConfig(path=str(make_eth3d(tmp_path / "cables_1"))))
    cam = ds.rig.camera
    assert (cam.width, cam.height, cam.fx, cam.cx, cam.cy) == (74, 46, 726.28, 354.65, 186.46)
    frames = list(ds)
    assert len(frames) == 4 and ds.skipped == {}
    assert frames[1].timestamp_ns == 3_476_361_000_000                  # seconds -> ns
    assert frames[0].gt_depth[0, 0] == pytest.approx(1.5)               # 7500 / 5000
    assert frames[2].gt_world_T_cam[0, 3] == pytest.approx(0.2)
    assert ds.imu.rate_hz == pytest.approx(250.0, rel=1e-3)
    assert [len(f.imu) for f in frames] == [0, 10, 10, 10]
    np.testing.assert_allclose(frames[1].imu[0].gyro, [0.01, -0.02, 0.03])
    np.testing.assert_allclose(frames[1].imu[0].accel, [0.3, -9.7, 0.5])


def test_imu_column_order_from_header_or_gravity(tmp_path):
    header = "# timestamp acc_x acc_y acc_z gyro_x gyro_y gyro_z"
    ds = Eth3dDataset(Eth3dConfig(path=str(make_eth3d(tmp_path / "a", imu_header=header, accel_first=True))))
    np.testing.assert_allclose(ds.imu.gyro[0], [0.01, -0.02, 0.03])
    # no header: the accelerometer is recognised by gravity
    ds = Eth3dDataset(Eth3dConfig(path=str(make_eth3d(tmp_path / "b", accel_first=True))))
    np.testing.assert_allclose(ds.imu.accel[0], [0.3, -9.7, 0.5])
    forced = Eth3dDataset(Eth3dConfig(path=str(tmp_path / "b"), imu_columns="gyro_first"))
    np.testing.assert_allclose(forced.imu.gyro[0], [0.3, -9.7, 0.5])


def test_missing_or_bad_calibration(tmp_path):
    root = make_eth3d(tmp_path / "s", frames=2)
    (root / "calibration.txt").write_text("726.28 726.28 354.65\n")
    with pytest.raises(DataError, match="calibration.txt:1: expected one line 'fx fy cx cy'"):
        Eth3dDataset(Eth3dConfig(path=str(root)))
    (root / "calibration.txt").unlink()
    with pytest.raises(DataError, match="missing calibration"):
        Eth3dDataset(Eth3dConfig(path=str(root)))


def test_bad_imu_rows(tmp_path):
    root = make_eth3d(tmp_path / "s", frames=2)
    lines = (root / "imu.txt").read_text().splitlines()
    lines[4] = lines[4].split()[0] + " nan 0 0 0 -9.8 0"
    (root / "imu.txt").write_text("\n".join(lines) + "\n")
    ds = Eth3dDataset(Eth3dConfig(path=str(root)))
    assert ds.skipped == {"NaN/inf row in imu.txt": 1}
    lines[6], lines[7] = lines[7], lines[6]
    (root / "imu.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="imu.txt:8"):
        Eth3dDataset(Eth3dConfig(path=str(root)))


#: a rotation error as in real calibration / pose files (7-Scenes redkitchen: max |R^T R - I| 3.8e-4)
NEAR = np.eye(3) + np.array([[1.9e-4, 1e-4, 0.0], [1e-4, 1.5e-4, 0.0], [0.0, 0.0, 1.5e-4]])


def test_imu_T_cam_file_slightly_off_is_repaired_far_off_refused(tmp_path):
    from scipy.spatial.transform import Rotation

    from smapkit.mapping.policy import is_rigid

    root = make_eth3d(tmp_path / "s", frames=2)
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_rotvec([0.0, 0.1, -1.5]).as_matrix()
    truth[:3, 3] = [0.02, -0.01, 0.005]
    off = truth.copy()
    off[:3, :3] = truth[:3, :3] @ NEAR
    np.savetxt(root / "imu_T_cam.txt", off)
    ds = Eth3dDataset(Eth3dConfig(path=str(root), imu_T_cam_file="imu_T_cam.txt"))
    assert is_rigid(ds.rig.imu_T_cam, atol=1e-9)
    np.testing.assert_allclose(ds.rig.imu_T_cam, truth, atol=1e-9)
    off[:3, :3] = truth[:3, :3] @ np.array([[1, 0.05, 0], [0, 1, 0], [0, 0, 1]])   # sheared
    np.savetxt(root / "imu_T_cam.txt", off)
    with pytest.raises(DataError, match=r"imu_T_cam.txt: not a rigid imu_T_cam"):
        Eth3dDataset(Eth3dConfig(path=str(root), imu_T_cam_file="imu_T_cam.txt"))
