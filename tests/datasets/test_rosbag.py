"""ROS bag loader: a tiny ROS 1 bag written with rosbags from a rendered synthetic sequence."""
import numpy as np
import pytest

import rosbags  # noqa: F401  the [test] extra installs it: missing is an error, not a skip

from smapkit.datasets.rosbag import RosbagConfig, RosbagDataset  # noqa: E402
from smapkit.datasets.rosbag_write import write_bag  # noqa: E402
from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset  # noqa: E402
from smapkit.core.errors import DataError  # noqa: E402


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    ds = SyntheticDataset(SyntheticConfig(width=128, height=96, duration_s=2,
                                          cache_dir=str(tmp_path_factory.getbasetemp() / "cache")))
    return list(ds), ds


def test_frames_imu_and_body_groundtruth_match_the_sequence(sequence, tmp_path):
    frames, ds = sequence
    body_T_cam = ds.rig.imu_T_cam  # the synthetic body frame is the IMU frame
    write_bag(tmp_path / "seq.bag", frames, body_T_cam=body_T_cam, encoding="bgr8")
    bag = RosbagDataset(RosbagConfig(path=str(tmp_path / "seq.bag"), groundtruth_topic="/gt/pose",
                                     calibration=str(ds.mav0 / "cam0" / "sensor.yaml"),
                                     imu_calibration=str(ds.mav0 / "imu0" / "sensor.yaml")))
    assert len(bag) == len(frames) and bag.skipped == {}
    assert bag.rig.camera == ds.rig.camera and np.allclose(bag.rig.imu_T_cam, ds.rig.imu_T_cam)
    got = list(bag)
    assert [g.timestamp_ns for g in got] == [f.timestamp_ns for f in frames]  # header stamps, not bag times
    for f, g in zip(frames, got):
        assert np.array_equal(g.image, f.image)
        assert np.allclose(g.gt_world_T_cam, f.gt_world_T_cam, atol=1e-9)
        assert len(g.imu) == len(f.imu)
        if f.imu:
            assert np.allclose(g.imu[-1].gyro, f.imu[-1].gyro) and np.allclose(g.imu[-1].accel, f.imu[-1].accel)
    gt_ts, gt_poses = bag.groundtruth_trajectory()
    assert len(gt_ts) == len(frames)


def test_compressed_images_and_stride(sequence, tmp_path):
    frames, ds = sequence
    write_bag(tmp_path / "c.bag", frames[:10], compressed=True)
    bag = RosbagDataset(RosbagConfig(path=str(tmp_path / "c.bag"), calibration=str(ds.mav0 / "cam0" / "sensor.yaml"),
                                     groundtruth_topic="/gt/pose", groundtruth_is_camera=True, stride=3))
    got = list(bag)
    assert [g.timestamp_ns for g in got] == [f.timestamp_ns for f in frames[:10:3]]
    assert np.array_equal(got[1].image, frames[3].image)
    assert np.allclose(got[1].gt_world_T_cam, frames[3].gt_world_T_cam, atol=1e-9)
    # IMU of the skipped frames is not lost: everything since the previous yielded frame
    assert len(got[1].imu) == sum(len(f.imu) for f in frames[1:4])


def test_bad_bags_are_one_line_errors(sequence, tmp_path):
    frames, ds = sequence
    write_bag(tmp_path / "s.bag", frames[:3])
    with pytest.raises(DataError, match="no intrinsics"):
        RosbagDataset(RosbagConfig(path=str(tmp_path / "s.bag")))
    with pytest.raises(DataError, match=r"no topic /cam1/image_raw .*the bag has: /cam0/image_raw"):
        RosbagDataset(RosbagConfig(path=str(tmp_path / "s.bag"), image_topic="/cam1/image_raw"))
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    with pytest.raises(DataError, match="cannot open as a ROS bag"):
        RosbagDataset(RosbagConfig(path=str(tmp_path / "junk.bag")))


def test_mapping_runs_on_a_bag(sequence, tmp_path):
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import run

    frames, ds = sequence
    write_bag(tmp_path / "seq.bag", frames)
    cfg = compose_config(["dataset=rosbag", f"dataset.path={tmp_path / 'seq.bag'}", "dataset.groundtruth_topic=/gt/pose",
                          "dataset.groundtruth_is_camera=true", f"dataset.calibration={ds.mav0 / 'cam0' / 'sensor.yaml'}",
                          "tracker=groundtruth", "mvs=planesweep", "mvs.width=64", "mvs.height=48", "mvs.num_planes=16",
                          "mvs.max_sources=3", "evaluation.mesh_samples=5000"])
    metrics = run(cfg, tmp_path / "run")
    assert metrics["frames"] == len(frames) and metrics["mapped_keyframes"] > 0
    assert metrics["trajectory"]["ate_rmse_m"] < 1e-6


def test_ros2_bag_folder(sequence, tmp_path):
    frames, ds = sequence
    write_bag(tmp_path / "ros2_bag", frames[:8], ros2=True)
    bag = RosbagDataset(RosbagConfig(path=str(tmp_path / "ros2_bag"), calibration=str(ds.mav0 / "cam0" / "sensor.yaml"),
                                     groundtruth_topic="/gt/pose", groundtruth_is_camera=True))
    got = list(bag)
    assert [g.timestamp_ns for g in got] == [f.timestamp_ns for f in frames[:8]]
    assert all(np.array_equal(g.image, f.image) for g, f in zip(got, frames))
    assert np.allclose(got[-1].gt_world_T_cam, frames[7].gt_world_T_cam, atol=1e-9)
    assert len(got[-1].imu) == len(frames[7].imu) > 0


def test_kalibr_camchain_and_check(sequence, tmp_path, capsys):
    """A TUM-VI-style Kalibr camchain gives the same rig; smapkit.check passes the bag."""
    from smapkit.check import main

    frames, ds = sequence
    write_bag(tmp_path / "s.bag", frames[:12])
    cam = ds.rig.camera
    T_cam_imu = np.linalg.inv(ds.rig.imu_T_cam)
    rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in T_cam_imu)
    (tmp_path / "camchain.yaml").write_text(
        "cam0:\n  camera_model: pinhole\n  distortion_model: radtan\n  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]\n"
        f"  intrinsics: [{cam.fx!r}, {cam.fy!r}, {cam.cx!r}, {cam.cy!r}]\n  resolution: [{cam.width}, {cam.height}]\n"
        f"  T_cam_imu: [{rows}]\n  rostopic: /cam0/image_raw\n")
    bag = RosbagDataset(RosbagConfig(path=str(tmp_path / "s.bag"), calibration=str(tmp_path / "camchain.yaml")))
    assert bag.rig.camera == cam and np.allclose(bag.rig.imu_T_cam, ds.rig.imu_T_cam)
    code = main(["dataset=rosbag", f"dataset.path={tmp_path / 's.bag'}", f"dataset.calibration={tmp_path / 'camchain.yaml'}",
                 "dataset.groundtruth_topic=/gt/pose", "dataset.groundtruth_is_camera=true"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "12 frames over" in text and "(gravity)" in text and "12/12 frames have a ground-truth pose" in text


#: a rotation error as in real calibration / pose files (7-Scenes redkitchen: max |R^T R - I| 3.8e-4)
NEAR = np.eye(3) + np.array([[1.9e-4, 1e-4, 0.0], [1e-4, 1.5e-4, 0.0], [0.0, 0.0, 1.5e-4]])


def _camchain(cam, T_cam_imu) -> str:
    rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in T_cam_imu)
    return ("cam0:\n  camera_model: pinhole\n  distortion_model: radtan\n  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]\n"
            f"  intrinsics: [{cam.fx!r}, {cam.fy!r}, {cam.cx!r}, {cam.cy!r}]\n  resolution: [{cam.width}, {cam.height}]\n"
            f"  T_cam_imu: [{rows}]\n  rostopic: /cam0/image_raw\n")


def test_camchain_T_cam_imu_slightly_off_is_repaired_far_off_refused(sequence, tmp_path):
    from smapkit.mapping.policy import is_rigid

    frames, ds = sequence
    write_bag(tmp_path / "s.bag", frames[:3])
    truth = np.linalg.inv(ds.rig.imu_T_cam)
    off = truth.copy()
    off[:3, :3] = truth[:3, :3] @ NEAR
    (tmp_path / "camchain.yaml").write_text(_camchain(ds.rig.camera, off))
    bag = RosbagDataset(RosbagConfig(path=str(tmp_path / "s.bag"), calibration=str(tmp_path / "camchain.yaml")))
    assert is_rigid(bag.rig.imu_T_cam, atol=1e-9)
    np.testing.assert_allclose(bag.rig.imu_T_cam, ds.rig.imu_T_cam, atol=1e-6)
    off[:3, :3] = truth[:3, :3] * 1.1
    (tmp_path / "camchain.yaml").write_text(_camchain(ds.rig.camera, off))
    with pytest.raises(DataError, match=r"camchain.yaml: not a rigid T_cam_imu"):
        RosbagDataset(RosbagConfig(path=str(tmp_path / "s.bag"), calibration=str(tmp_path / "camchain.yaml")))
