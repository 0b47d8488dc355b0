"""Write frames as a ROS bag (ROS 1 ``.bag`` or a ROS 2 bag folder) with ``rosbags``: to share
a recording with ROS tools, and to make test and benchmark bags for ``dataset=rosbag``."""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from smapkit.core.geometry import rotation_to_quat
from smapkit.core.types import Frame


def write_bag(path: str | Path, frames: Iterable[Frame], *, encoding: str = "rgb8",
              body_T_cam: Optional[np.ndarray] = None, compressed: bool = False, ros2: bool = False,
              image_topic: str = "/cam0/image_raw", imu_topic: str = "/imu0",
              pose_topic: Optional[str] = "/gt/pose") -> None:
    """Write ``frames`` as a bag: images on ``image_topic`` (``sensor_msgs/Image`` in
    ``encoding`` rgb8 / bgr8, mono8 for gray frames, or PNG ``CompressedImage``), their IMU
    samples on ``imu_topic`` and their ground-truth poses on ``pose_topic`` (``PoseStamped`` of
    the body, ``gt_world_T_cam @ inv(body_T_cam)``, or of the camera when ``body_T_cam`` is
    None). Headers carry the sensor times; the bag's receive times lag them slightly."""
    import cv2
    from rosbags.typesys import Stores, get_typestore

    if ros2:
        from rosbags.rosbag2 import Writer as Writer2

        store = get_typestore(Stores.ROS2_HUMBLE)
        open_writer, serialize = (lambda: Writer2(Path(path), version=9)), store.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer as Writer1

        store = get_typestore(Stores.ROS1_NOETIC)
        open_writer, serialize = (lambda: Writer1(Path(path))), store.serialize_ros1
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Vector3, Quaternion, Point = (T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"],
                                  T["geometry_msgs/msg/Point"])
    zeros9 = np.zeros(9)

    def header(ns: int, seq: int):
        stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        return Header(stamp=stamp, frame_id="cam0") if ros2 else Header(seq=seq, stamp=stamp, frame_id="cam0")

    image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    with open_writer() as writer:
        cam = writer.add_connection(image_topic, image_type, typestore=store)
        imu = writer.add_connection(imu_topic, "sensor_msgs/msg/Imu", typestore=store)
        gt = writer.add_connection(pose_topic, "geometry_msgs/msg/PoseStamped", typestore=store) if pose_topic else None
        for seq, f in enumerate(frames):
            for s in f.imu:
                msg = T["sensor_msgs/msg/Imu"](
                    header=header(s.timestamp_ns, seq), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=zeros9, angular_velocity=Vector3(x=s.gyro[0], y=s.gyro[1], z=s.gyro[2]),
                    angular_velocity_covariance=zeros9,
                    linear_acceleration=Vector3(x=s.accel[0], y=s.accel[1], z=s.accel[2]),
                    linear_acceleration_covariance=zeros9)
                writer.write(imu, s.timestamp_ns + 1000, serialize(msg, "sensor_msgs/msg/Imu"))
            if compressed:
                bgr = f.image if f.image.ndim == 2 else cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR)
                _, buf = cv2.imencode(".png", bgr)
                msg = T[image_type](header=header(f.timestamp_ns, seq), format="png", data=buf.reshape(-1))
            else:
                gray = f.image.ndim == 2
                image = f.image if gray or encoding == "rgb8" else f.image[:, :, ::-1].copy()
                h, w = image.shape[:2]
                msg = T[image_type](header=header(f.timestamp_ns, seq), height=h, width=w,
                                    encoding="mono8" if gray else encoding, is_bigendian=0,
                                    step=w * (1 if gray else 3), data=image.reshape(-1))
            writer.write(cam, f.timestamp_ns + 5_000_000, serialize(msg, image_type))
            if gt is not None and f.gt_world_T_cam is not None:
                pose = f.gt_world_T_cam if body_T_cam is None else f.gt_world_T_cam @ np.linalg.inv(body_T_cam)
                qx, qy, qz, qw = rotation_to_quat(pose[:3, :3])
                msg = T["geometry_msgs/msg/PoseStamped"](
                    header=header(f.timestamp_ns, seq), pose=T["geometry_msgs/msg/Pose"](
                        position=Point(x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]),
                        orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)))
                writer.write(gt, f.timestamp_ns + 1000, serialize(msg, "geometry_msgs/msg/PoseStamped"))
