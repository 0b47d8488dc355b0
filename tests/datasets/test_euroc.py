"""EuRoC loader: the real V1_01 micro excerpt, V1_02's IMU/ground truth, and bad input."""
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from smapkit.datasets.base import SkipCounter
from smapkit.datasets.euroc import (EurocConfig, EurocDataset, read_euroc_imu, read_euroc_poses,
                                    read_euroc_yaml)
from smapkit.core.errors import DataError

T0 = 1_403_715_273_262_142_976
FRAME_NS = 50_000_000
IMU_NS = 5_000_000


# ----------------------------------------------------------------------------- real data

@pytest.fixture
def micro(shared_data) -> Path:
    return shared_data / "euroc_v101_micro"


@pytest.fixture
def micro_gt(micro) -> EurocDataset:
    return EurocDataset(EurocConfig(path=str(micro), groundtruth_file="V101_cam0_groundtruth.txt"))


def test_micro_frames_and_calibration(micro_gt):
    ds = micro_gt
    assert len(ds) == 95
    cam = ds.rig.camera
    assert (cam.width, cam.height) == (752, 480)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (458.654, 457.296, 367.215, 248.375)
    assert cam.distortion == ()                              # frames are undistorted
    assert ds.rig.imu_T_cam[0, 3] == pytest.approx(-0.0216401454975)   # T_BS of cam0
    assert ds.rig.imu_noise.gyro_noise_density == pytest.approx(1.6968e-04)
    assert ds.rig.imu_noise.accel_random_walk == pytest.approx(3.0e-3)
    assert ds.skipped == {}


def test_micro_imu_rate_and_gyro_bias_at_rest(micro_gt):
    ds = micro_gt
    assert len(ds.imu) == 29120
    assert ds.imu.rate_hz == pytest.approx(200.0, rel=1e-3)
    frames = []
    for i, frame in enumerate(ds):
        frames.append(frame)
        if i == 0:
            assert frame.imu == ()                           # the stream starts at the first frame
            assert frame.image.shape == (480, 752) and frame.image.dtype == np.uint8
    counts = [len(f.imu) for f in frames[1:]]
    assert set(counts) == {10}                               # 200 Hz / 20 Hz
    for prev, cur in zip(frames, frames[1:]):
        assert all(prev.timestamp_ns < s.timestamp_ns <= cur.timestamp_ns for s in cur.imu)
    gyro = np.array([s.gyro for f in frames for s in f.imu])
    np.testing.assert_allclose(gyro.mean(axis=0), [-0.0022, 0.0207, 0.0764], atol=0.005)
    accel = np.array([s.accel for f in frames for s in f.imu])
    assert np.linalg.norm(accel.mean(axis=0)) == pytest.approx(9.81, abs=0.2)


def test_micro_groundtruth_coverage(micro_gt):
    with_gt = [r.gt_world_T_cam is not None for r in micro_gt.records]
    assert with_gt == [False] * 21 + [True] * 74             # frames 21..94
    times, poses = micro_gt.groundtruth_trajectory()
    assert len(times) == 74 and times[0] == 1403715274312143104 == micro_gt.records[21].timestamp_ns
    # first row of V101_cam0_groundtruth.txt: position and a w-first quaternion
    np.testing.assert_allclose(poses[0, :3, 3], [0.8687393558, 2.2070275302, 0.9257726725])
    q = Rotation.from_matrix(poses[0, :3, :3]).as_quat()
    q = q if q[3] > 0 else -q
    np.testing.assert_allclose(q, [0.6262011737, -0.5441421096, 0.361026079545, 0.4259596512], atol=1e-6)
    # the drone sits still at the start: the camera moves by millimetres
    assert np.linalg.norm(poses[-1, :3, 3] - poses[0, :3, 3]) < 0.01


def test_micro_without_groundtruth_file_has_none(micro):
    ds = EurocDataset(EurocConfig(path=str(micro / "mav0"), max_frames=3, use_imu=False))
    assert len(ds) == 3 and ds.groundtruth_trajectory() is None and ds.imu is None
    assert ds.rig.imu_noise is None and ds.groundtruth_points() is None


def test_micro_undistortion_changes_pixels_not_size(micro):
    raw = EurocDataset(EurocConfig(path=str(micro), undistort=False, max_frames=1))
    und = EurocDataset(EurocConfig(path=str(micro), max_frames=1))
    a, b = next(iter(raw)).image, next(iter(und)).image
    assert a.shape == b.shape
    assert raw.rig.camera.distortion[0] == pytest.approx(-0.28340811)
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 2


def test_micro_stride_keeps_all_imu_samples(micro):
    ds = EurocDataset(EurocConfig(path=str(micro), start=4, stride=3, max_frames=10))
    frames = list(ds)
    assert len(frames) == 10 and frames[0].timestamp_ns == T0 + 4 * FRAME_NS
    assert [f.index for f in frames] == list(range(10))
    assert all(len(f.imu) == 30 for f in frames[1:])


def test_v102_imu_and_body_groundtruth(shared_data):
    mav0 = shared_data / "euroc_v102_imu_gt" / "mav0"
    skips = SkipCounter("v102")
    imu = read_euroc_imu(mav0 / "imu0" / "data.csv", skips)
    assert len(imu) == 7999 and imu.rate_hz == pytest.approx(200.0, rel=1e-3)
    assert np.linalg.norm(imu.accel.mean(axis=0)) == pytest.approx(9.81, abs=0.3)
    times, poses = read_euroc_poses(mav0 / "gt0" / "data.csv", skips)
    assert len(times) == 3340
    assert 1e9 / np.median(np.diff(times)) == pytest.approx(40.0, rel=1e-3)
    np.testing.assert_allclose(poses[0, :3, 3], [0.515292, 1.996597, 0.971028])
    R = poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    assert skips.counts == {}


# ----------------------------------------------------------------------------- fixtures

CAM_YAML = """%YAML:1.0
sensor_type: camera
T_BS:
  cols: 4
  rows: 4
  data: [0.0, -1.0, 0.0, 0.1,
         1.0, 0.0, 0.0, 0.0,
         0.0, 0.0, 1.0, 0.0,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [64, 48]
camera_model: pinhole
intrinsics: [40.0, 40.0, 32.0, 24.0]
distortion_model: radial-tangential
distortion_coefficients: [-0.1, 0.01, 0.0, 0.0]
"""

IMU_YAML = """%YAML:1.0
sensor_type: imu
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
rate_hz: 200
gyroscope_noise_density: 1.0e-04
gyroscope_random_walk: 2.0e-05
accelerometer_noise_density: 2.0e-3
accelerometer_random_walk: 3.0e-3
"""


def make_euroc(root: Path, frames: int = 6, imu_rows: list[str] | None = None,
               cam_rows: list[str] | None = None, gt_rows: list[str] | None = None) -> Path:
    cam = root / "mav0" / "cam0"
    (cam / "data").mkdir(parents=True)
    (cam / "sensor.yaml").write_text(CAM_YAML)
    rng = np.random.default_rng(0)
    stamps = [T0 + i * FRAME_NS for i in range(frames)]
    for t in stamps:
        cv2.imwrite(str(cam / "data" / f"{t}.png"), rng.integers(0, 255, (48, 64), dtype=np.uint8))
    rows = cam_rows if cam_rows is not None else [f"{t},{t}.png" for t in stamps]
    (cam / "data.csv").write_text("#timestamp [ns],filename\n" + "\n".join(rows) + "\n")
    imu = root / "mav0" / "imu0"
    imu.mkdir()
    (imu / "sensor.yaml").write_text(IMU_YAML)
    if imu_rows is None:
        imu_rows = [f"{T0 + k * IMU_NS},0.01,0.02,0.03,0.0,0.0,9.81" for k in range(10 * frames)]
    (imu / "data.csv").write_text("#timestamp [ns],wx,wy,wz,ax,ay,az\n" + "\n".join(imu_rows) + "\n")
    if gt_rows is not None:
        gt = root / "mav0" / "state_groundtruth_estimate0"
        gt.mkdir()
        (gt / "data.csv").write_text("#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z\n" + "\n".join(gt_rows) + "\n")
    return root


def test_fixture_reads_and_undistorts(tmp_path):
    ds = EurocDataset(EurocConfig(path=str(make_euroc(tmp_path))))
    assert len(ds) == 6 and ds.skipped == {}
    frames = list(ds)
    assert [len(f.imu) for f in frames] == [0, 10, 10, 10, 10, 10]
    np.testing.assert_allclose(frames[1].imu[0].gyro, [0.01, 0.02, 0.03])
    assert ds.rig.imu_noise.gyro_noise_density == pytest.approx(1e-4)


def test_body_groundtruth_becomes_the_camera_pose(tmp_path):
    # body moves along x at 1 m/s, rotated 90 deg about z; cam = body @ T_BS
    q = Rotation.from_rotvec([0, 0, np.pi / 2]).as_quat()    # x y z w
    gt = [f"{T0 + k * 10_000_000},{k * 0.01},0,0,{q[3]},{q[0]},{q[1]},{q[2]}" for k in range(0, 30)]
    ds = EurocDataset(EurocConfig(path=str(make_euroc(tmp_path, gt_rows=gt))))
    body_T_cam = np.array([[0, -1, 0, 0.1], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    for i, r in enumerate(ds.records):
        world_T_body = np.eye(4)
        world_T_body[:3, :3] = Rotation.from_quat(q).as_matrix()
        world_T_body[0, 3] = i * 0.05
        if i * FRAME_NS <= 29 * 10_000_000:
            np.testing.assert_allclose(r.gt_world_T_cam, world_T_body @ body_T_cam, atol=1e-9)
        else:
            assert r.gt_world_T_cam is None                  # beyond the ground truth


def test_gt_interpolates_between_samples(tmp_path):
    gt = [f"{T0 - 25_000_000 + k * FRAME_NS},{k * 1.0},0,0,1,0,0,0" for k in range(8)]
    ds = EurocDataset(EurocConfig(path=str(make_euroc(tmp_path, gt_rows=gt))))
    # frame i sits halfway between samples i and i+1 -> x = i + 0.5; then times T_BS
    x = [r.gt_world_T_cam[0, 3] - 0.1 for r in ds.records]
    np.testing.assert_allclose(x, np.arange(6) + 0.5, atol=1e-9)


# ----------------------------------------------------------------------------- bad input

def test_missing_path_and_layout(tmp_path):
    with pytest.raises(DataError, match="expected layout"):
        EurocDataset(EurocConfig(path=str(tmp_path / "absent")))
    with pytest.raises(DataError, match="no mav0 folder"):
        EurocDataset(EurocConfig(path=str(tmp_path)))
    with pytest.raises(DataError, match="no dataset path"):
        EurocDataset(EurocConfig())


def test_missing_and_broken_calibration(tmp_path):
    root = make_euroc(tmp_path)
    yaml_path = root / "mav0" / "cam0" / "sensor.yaml"
    yaml_path.write_text(CAM_YAML.replace("intrinsics: [40.0, 40.0, 32.0, 24.0]\n", ""))
    with pytest.raises(DataError, match="'intrinsics' is missing") as err:
        EurocDataset(EurocConfig(path=str(root)))
    assert err.value.path == yaml_path
    yaml_path.unlink()
    with pytest.raises(DataError, match="sensor.yaml"):
        EurocDataset(EurocConfig(path=str(root)))
    (root / "mav0" / "imu0" / "sensor.yaml").unlink()
    yaml_path.write_text(CAM_YAML)
    with pytest.raises(DataError, match="imu0/sensor.yaml"):
        EurocDataset(EurocConfig(path=str(root)))


def test_yaml_directive_is_stripped(micro):
    data = read_euroc_yaml(micro / "mav0" / "cam0" / "sensor.yaml")
    assert data["intrinsics"] == [458.654, 457.296, 367.215, 248.375]


def test_truncated_csv_rows(tmp_path):
    stamps = [T0 + i * FRAME_NS for i in range(6)]
    rows = [f"{t},{t}.png" for t in stamps[:-1]] + [f"{stamps[-1]}"]       # last row cut
    ds = EurocDataset(EurocConfig(path=str(make_euroc(tmp_path / "a", cam_rows=rows))))
    assert len(ds) == 5 and ds.skipped == {"truncated last row of data.csv": 1}
    imu = [f"{T0 + k * IMU_NS},0.01,0.02,0.03,0.0,0.0,9.81" for k in range(60)]
    imu[30] = imu[30].rsplit(",", 2)[0]                                      # a row in the middle
    with pytest.raises(DataError, match="expected 7") as err:
        EurocDataset(EurocConfig(path=str(make_euroc(tmp_path / "b", imu_rows=imu))))
    assert err.value.line == 32 and err.value.path.name == "data.csv"


def test_non_monotonic_and_repeated_timestamps(tmp_path):
    stamps = [T0 + i * FRAME_NS for i in range(6)]
    rows = [f"{t},{t}.png" for t in stamps]
    rows[3], rows[4] = rows[4], rows[3]
    with pytest.raises(DataError, match="earlier than the previous") as err:
        EurocDataset(EurocConfig(path=str(make_euroc(tmp_path / "a", cam_rows=rows))))
    assert err.value.line == 6                               # header is line 1
    imu = [f"{T0 + k * IMU_NS},0.01,0.02,0.03,0.0,0.0,9.81" for k in range(60)]
    imu.insert(20, imu[19])
    ds = EurocDataset(EurocConfig(path=str(make_euroc(tmp_path / "b", imu_rows=imu))))
    assert ds.skipped == {"repeated timestamp in data.csv": 1} and len(ds.imu) == 60


def test_nan_and_inf_imu_rows_are_skipped(tmp_path, caplog):
    imu = [f"{T0 + k * IMU_NS},0.01,0.02,0.03,0.0,0.0,9.81" for k in range(60)]
    imu[12] = f"{T0 + 12 * IMU_NS},nan,0.02,0.03,0.0,0.0,9.81"
    imu[13] = f"{T0 + 13 * IMU_NS},0.01,0.02,0.03,inf,0.0,9.81"
    with caplog.at_level("WARNING", logger="smapkit.datasets"):
        ds = EurocDataset(EurocConfig(path=str(make_euroc(tmp_path, imu_rows=imu))))
    assert ds.skipped == {"NaN/inf row in data.csv": 2}
    assert caplog.text.count("NaN/inf") == 1
    samples = [s for f in ds for s in f.imu]
    assert len(samples) == 48 and all(np.isfinite(s.gyro).all() and np.isfinite(s.accel).all() for s in samples)


def test_missing_and_corrupt_images(tmp_path):
    root = make_euroc(tmp_path, frames=8)
    data = root / "mav0" / "cam0" / "data"
    files = sorted(data.iterdir())
    files[2].unlink()                                        # listed but missing: skipped at build
    files[5].write_bytes(b"\x89PNG\r\n\x1a\n not really")    # corrupt: skipped while iterating
    ds = EurocDataset(EurocConfig(path=str(root)))
    assert len(ds) == 7 and ds.skipped == {"image listed but missing (frame skipped)": 1}
    frames = list(ds)
    assert len(frames) == 6
    assert ds.skipped["unreadable image (frame skipped)"] == 1
    # no IMU sample is lost around the skipped frames: each frame starts where the last ended
    assert sum(len(f.imu) for f in frames) == sum(
        1 for t in ds.imu.timestamps_ns if frames[0].timestamp_ns < t <= frames[-1].timestamp_ns)
    list(ds)
    assert ds.skipped["unreadable image (frame skipped)"] == 1   # counted once over two passes


def test_image_of_the_wrong_size(tmp_path):
    root = make_euroc(tmp_path, frames=3)
    first = sorted((root / "mav0" / "cam0" / "data").iterdir())[0]
    cv2.imwrite(str(first), np.zeros((40, 60), np.uint8))
    with pytest.raises(DataError, match="calibration says 64x48"):
        list(EurocDataset(EurocConfig(path=str(root))))


def test_depth_in_wrong_units_is_refused(tmp_path):
    root = make_euroc(tmp_path, frames=3)
    depth = root / "mav0" / "depth0" / "data"
    depth.mkdir(parents=True)
    for f in (root / "mav0" / "cam0" / "data").iterdir():
        cv2.imwrite(str(depth / f.name), np.full((48, 64), 30000, np.uint16))   # 30 m median
    with pytest.raises(DataError, match="implausible"):
        EurocDataset(EurocConfig(path=str(root)))
    ds = EurocDataset(EurocConfig(path=str(root), check_depth_units=False))
    assert next(iter(ds)).gt_depth.max() == pytest.approx(30.0)


#: a rotation error as in real calibration / pose files (7-Scenes redkitchen: max |R^T R - I| 3.8e-4)
NEAR = np.eye(3) + np.array([[1.9e-4, 1e-4, 0.0], [1e-4, 1.5e-4, 0.0], [0.0, 0.0, 1.5e-4]])


def _cam_yaml_with_T_BS(T: np.ndarray) -> str:
    rows = ",\n         ".join(", ".join(repr(float(v)) for v in row) for row in T)
    start = CAM_YAML.index("  data: [")
    end = CAM_YAML.index("]", start) + 1
    return CAM_YAML[:start] + f"  data: [{rows}]" + CAM_YAML[end:]


def test_T_BS_slightly_off_orthonormal_is_repaired_far_off_refused(tmp_path):
    from smapkit.mapping.policy import is_rigid

    root = make_euroc(tmp_path)
    yaml_path = root / "mav0" / "cam0" / "sensor.yaml"
    truth = np.array([[0.0, -1.0, 0.0, 0.1], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    off = truth.copy()
    off[:3, :3] = truth[:3, :3] @ NEAR
    yaml_path.write_text(_cam_yaml_with_T_BS(off))
    ds = EurocDataset(EurocConfig(path=str(root)))
    assert is_rigid(ds.rig.imu_T_cam, atol=1e-9)
    np.testing.assert_allclose(ds.rig.imu_T_cam, truth, atol=1e-9)
    off[:3, :3] = truth[:3, :3] * 1.1
    yaml_path.write_text(_cam_yaml_with_T_BS(off))
    with pytest.raises(DataError, match=r"cam0/sensor.yaml: not a rigid T_BS"):
        EurocDataset(EurocConfig(path=str(root)))


def test_groundtruth_quaternion_far_from_unit_is_refused(tmp_path):
    rows = [f"{T0 + i * FRAME_NS},{i * 0.1},0,0,1,0,0,0" for i in range(6)]
    rows[3] = f"{T0 + 3 * FRAME_NS},0.3,0,0,0.5,0,0,0"            # |q| = 0.5: a wrong column?
    root = make_euroc(tmp_path, gt_rows=rows)
    with pytest.raises(DataError, match=r"state_groundtruth_estimate0/data.csv:5: .*quaternion"):
        EurocDataset(EurocConfig(path=str(root)))
