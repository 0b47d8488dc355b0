"""ROS bag loader: a tiny ROS 1 bag written with rosbags from a rendered synthetic sequence."""
import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed (pip install rosbags)")

from smapkit.datasets.rosbag import RosbagConfig, RosbagDataset  # noqa: E402
from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset  # noqa: E402
from smapkit.errors import DataError  # noqa: E402
from smapkit.geometry import rotation_to_quat  # noqa: E402


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    ds = SyntheticDataset(SyntheticConfig(width=128, height=96, duration_s=2,
                                          cache_dir=str(tmp_path_factory.getbasetemp() / "cache")))
    return list(ds), ds


def write_bag(path, frames, rig, *, encoding="rgb8", body_T_cam=None, compressed=False, ros2=False):
    """A ROS 1 bag (or a ROS 2 bag folder): /cam0/image_raw, /imu0 and /gt/pose (PoseStamped of
    the body, or of the camera when ``body_T_cam`` is None), stamped with the frame's time in
    their headers."""
    import cv2
    from rosbags.typesys import Stores, get_typestore

    if ros2:
        from rosbags.rosbag2 import Writer as Writer2

        store = get_typestore(Stores.ROS2_HUMBLE)
        open_writer, serialize = (lambda: Writer2(path, version=9)), store.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer as Writer1

        store = get_typestore(Stores.ROS1_NOETIC)
        open_writer, serialize = (lambda: Writer1(path)), store.serialize_ros1
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Vector3, Quaternion, Point = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]

    def header(ns, seq):
        stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        return Header(stamp=stamp, frame_id="cam0") if ros2 else Header(seq=seq, stamp=stamp, frame_id="cam0")

    image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    with open_writer() as writer:
        cam = writer.add_connection("/cam0/image_raw", image_type, typestore=store)
        imu = writer.add_connection("/imu0", "sensor_msgs/msg/Imu", typestore=store)
        gt = writer.add_connection("/gt/pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        seq = 0
        for f in frames:
            for s in f.imu:
                msg = T["sensor_msgs/msg/Imu"](
                    header=header(s.timestamp_ns, seq), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=np.zeros(9), angular_velocity=Vector3(x=s.gyro[0], y=s.gyro[1], z=s.gyro[2]),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=Vector3(x=s.accel[0], y=s.accel[1], z=s.accel[2]),
                    linear_acceleration_covariance=np.zeros(9))
                writer.write(imu, s.timestamp_ns + 1000, serialize(msg, "sensor_msgs/msg/Imu"))
            if compressed:
                ok, buf = cv2.imencode(".png", cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
                msg = T[image_type](header=header(f.timestamp_ns, seq), format="png", data=buf.reshape(-1))
            else:
                image = f.image if encoding == "rgb8" else f.image[:, :, ::-1].copy()
                h, w = image.shape[:2]
                msg = T[image_type](header=header(f.timestamp_ns, seq), height=h, width=w, encoding=encoding,
                                    is_bigendian=0, step=w * 3, data=image.reshape(-1))
            writer.write(cam, f.timestamp_ns + 5_000_000, serialize(msg, image_type))  # received later
            pose = f.gt_world_T_cam if body_T_cam is None else f.gt_world_T_cam @ np.linalg.inv(body_T_cam)
            qx, qy, qz, qw = rotation_to_quat(pose[:3, :3])
            msg = T["geometry_msgs/msg/PoseStamped"](header=header(f.timestamp_ns, seq), pose=T["geometry_msgs/msg/Pose"](
                position=Point(x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)))
            writer.write(gt, f.timestamp_ns + 1000, serialize(msg, "geometry_msgs/msg/PoseStamped"))
            seq += 1


def test_frames_imu_and_body_groundtruth_match_the_sequence(sequence, tmp_path):
    frames, ds = sequence
    body_T_cam = ds.rig.imu_T_cam  # the synthetic body frame is the IMU frame
    write_bag(tmp_path / "seq.bag", frames, ds.rig, body_T_cam=body_T_cam, encoding="bgr8")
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
    write_bag(tmp_path / "c.bag", frames[:10], ds.rig, compressed=True)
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
    write_bag(tmp_path / "s.bag", frames[:3], ds.rig)
    with pytest.raises(DataError, match="no intrinsics"):
        RosbagDataset(RosbagConfig(path=str(tmp_path / "s.bag")))
    with pytest.raises(DataError, match=r"no topic /cam1/image_raw .*the bag has: /cam0/image_raw"):
        RosbagDataset(RosbagConfig(path=str(tmp_path / "s.bag"), image_topic="/cam1/image_raw"))
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all")
    with pytest.raises(DataError, match="cannot open as a ROS bag"):
        RosbagDataset(RosbagConfig(path=str(tmp_path / "junk.bag")))


def test_mapping_runs_on_a_bag(sequence, tmp_path):
    from smapkit.config import compose_config
    from smapkit.runner import run

    frames, ds = sequence
    write_bag(tmp_path / "seq.bag", frames, ds.rig)
    cfg = compose_config(["dataset=rosbag", f"dataset.path={tmp_path / 'seq.bag'}", "dataset.groundtruth_topic=/gt/pose",
                          "dataset.groundtruth_is_camera=true", f"dataset.calibration={ds.mav0 / 'cam0' / 'sensor.yaml'}",
                          "tracker=groundtruth", "mvs.width=64", "mvs.height=48", "mvs.num_planes=16",
                          "mvs.max_sources=3", "evaluation.mesh_samples=5000"])
    metrics = run(cfg, tmp_path / "run")
    assert metrics["frames"] == len(frames) and metrics["mapped_keyframes"] > 0
    assert metrics["trajectory"]["ate_rmse_m"] < 1e-6


def test_ros2_bag_folder(sequence, tmp_path):
    frames, ds = sequence
    write_bag(tmp_path / "ros2_bag", frames[:8], ds.rig, ros2=True)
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
    write_bag(tmp_path / "s.bag", frames[:12], ds.rig)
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
