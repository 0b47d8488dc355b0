"""ROS bags (ROS 1 ``.bag`` or a ROS 2 bag folder) read with ``rosbags``, no ROS install
(``dataset=rosbag``).

EuRoC and TUM-VI are distributed as bags too. Options name the topics::

    python -m smapkit dataset=rosbag dataset.path=V1_01_easy.bag \\
        dataset.calibration=V1_01_easy/mav0/cam0/sensor.yaml dataset.imu_calibration=.../imu0/sensor.yaml

- ``image_topic``: ``sensor_msgs/Image`` (mono8, rgb8, bgr8, rgba8, bgra8) or
  ``sensor_msgs/CompressedImage`` (JPEG/PNG).
- ``imu_topic``: ``sensor_msgs/Imu`` (empty: none).
- Intrinsics from ``camera_info_topic`` (``sensor_msgs/CameraInfo``, plumb_bob or equidistant)
  or from ``calibration``: a EuRoC ``sensor.yaml`` (``intrinsics``, ``distortion_coefficients``,
  ``resolution``, ``T_BS``) or a Kalibr ``camchain.yaml`` (entry ``calibration_camera``, with
  ``T_cam_imu``; TUM-VI ships these); one of them is required (bags of EuRoC and TUM-VI carry
  no camera info).
- ``groundtruth_topic``: ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
  ``TransformStamped`` or ``nav_msgs/Odometry``; body poses (turned into camera poses with the
  calibration's ``T_BS``) unless ``groundtruth_is_camera``.

Timestamps are the messages' header stamps (``time=header``) or the bag's receive times
(``time=bag``). Header stamps are read from the raw message bytes at build time, so indexing
a long bag does not decode its images; images are decoded one frame at a time while iterating.
"""
from __future__ import annotations

import struct
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import cv2
import numpy as np

from smapkit.datasets.base import DatasetConfig, SkipCounter, as_config, log, select_frames
from smapkit.datasets.images import Undistorter
from smapkit.datasets.imu import ImuStream
from smapkit.datasets.poses import RotationCheck, interpolate_poses, poses_from_tq
from smapkit.core.errors import DataError, SmapkitError
from smapkit.core.interfaces import Dataset, PluginSpec
from smapkit.core.types import Frame, ImuNoise, PinholeCamera, SensorRig

LAYOUT = ("a ROS 1 .bag file or a ROS 2 bag folder (metadata.yaml + .db3/.mcap) with an image topic, "
          "optional IMU / camera-info / ground-truth topics")


@dataclass
class RosbagConfig(DatasetConfig):
    """A ROS 1 or ROS 2 bag: camera images, IMU and optional ground truth."""

    image_topic: str = "/cam0/image_raw"
    imu_topic: Optional[str] = "/imu0"            # "" or null: no IMU
    camera_info_topic: Optional[str] = None       # sensor_msgs/CameraInfo (else calibration)
    calibration: Optional[str] = None             # EuRoC cam0/sensor.yaml or Kalibr camchain.yaml
    calibration_camera: str = "cam0"              # the camchain entry of the image topic's camera
    imu_calibration: Optional[str] = None         # EuRoC imu0/sensor.yaml (noise densities, T_BS)
    groundtruth_topic: Optional[str] = None       # PoseStamped / TransformStamped / Odometry
    groundtruth_is_camera: bool = False           # ground truth already of the camera (else of the body)
    groundtruth_max_gap_s: float = 0.1            # no ground truth across gaps longer than this
    time: str = "header"                          # header | bag: which clock stamps each message
    undistort: bool = True                        # undistort images to the same K


@contextmanager
def open_bag(path: Path):
    """An open ``rosbags`` AnyReader of ``path``; DataError when it is no readable bag."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise SmapkitError("dataset=rosbag needs the rosbags package: pip install rosbags") from None
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own error classes for unreadable bags
        raise DataError(path, f"cannot open as a ROS bag ({type(exc).__name__}: {exc}); expected {LAYOUT}") from None
    try:
        yield reader
    finally:
        reader.close()


def _header_ns(raw: bytes | memoryview, ros2: bool) -> Optional[int]:
    """The header stamp of a serialised message whose first field is ``std_msgs/Header``."""
    raw = bytes(raw[:16])
    try:
        if ros2:  # CDR: 4-byte encapsulation header, then int32 sec, uint32 nanosec
            endian = "<" if raw[1] == 1 else ">"
            sec, nsec = struct.unpack_from(endian + "iI", raw, 4)
        else:     # ROS 1: uint32 seq, uint32 secs, uint32 nsecs
            sec, nsec = struct.unpack_from("<II", raw, 4)
    except struct.error:
        return None
    return int(sec) * 1_000_000_000 + int(nsec)


def _stamp_ns(header) -> int:
    stamp = header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0)))


def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """An 8-bit HxW gray or HxWx3 RGB image from a ``sensor_msgs`` Image or CompressedImage."""
    if msgtype.endswith("CompressedImage"):
        image = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise DataError(where, f"compressed image ({msg.format}) cannot be decoded")
        if image.dtype != np.uint8:
            raise DataError(where, f"expected an 8-bit image, got {image.dtype}")
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB)
        return np.ascontiguousarray(image)
    channels = {"mono8": 1, "8UC1": 1, "rgb8": 3, "bgr8": 3, "8UC3": 3, "rgba8": 4, "bgra8": 4}
    encoding = str(msg.encoding)
    if encoding not in channels:
        raise DataError(where, f"image encoding '{encoding}' is not supported (8-bit: "
                               f"{', '.join(channels)})")
    n = channels[encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(bytes(msg.data), np.uint8)
    if data.size < h * step or step < w * n:
        raise DataError(where, f"image data holds {data.size} bytes, expected {h} rows of {step}")
    image = data[:h * step].reshape(h, step)[:, :w * n].reshape(h, w, n) if n > 1 else \
        data[:h * step].reshape(h, step)[:, :w]
    if encoding in ("bgr8", "8UC3"):
        image = image[:, :, ::-1]
    elif encoding == "rgba8":
        image = image[:, :, :3]
    elif encoding == "bgra8":
        image = image[:, :, 2::-1]
    return np.ascontiguousarray(image)


def _pose_of(msg, msgtype: str, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(t (3,), q xyzw (4,)) of a pose-like message."""
    if msgtype.endswith("TransformStamped"):
        p, q = msg.transform.translation, msg.transform.rotation
    elif msgtype.endswith("PoseWithCovarianceStamped") or msgtype.endswith("Odometry"):
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
    elif msgtype.endswith("PoseStamped"):
        p, q = msg.pose.position, msg.pose.orientation
    else:
        raise DataError(where, f"ground-truth topic type {msgtype} is not supported (PoseStamped, "
                               f"PoseWithCovarianceStamped, TransformStamped, Odometry)")
    return np.array([p.x, p.y, p.z], np.float64), np.array([q.x, q.y, q.z, q.w], np.float64)


def read_camera_calibration(path: Path, camera: str = "cam0") -> tuple[PinholeCamera, np.ndarray, str]:
    """(raw camera, body_T_cam, distortion model) from a EuRoC ``sensor.yaml`` (``T_BS``) or a
    Kalibr ``camchain.yaml`` (``camera`` entry; TUM-VI ships these; its IMU is the body,
    ``body_T_cam = inv(T_cam_imu)``)."""
    from smapkit.datasets.euroc import read_euroc_camera, read_euroc_yaml

    data = read_euroc_yaml(path)
    if "T_BS" in data or "intrinsics" in data:
        return read_euroc_camera(path)
    if camera not in data or not isinstance(data[camera], dict):
        raise DataError(path, f"neither a EuRoC sensor.yaml (T_BS, intrinsics) nor a Kalibr camchain with "
                              f"an entry '{camera}' (set dataset.calibration_camera)")
    cam = data[camera]
    try:
        fx, fy, cx, cy = (float(v) for v in cam["intrinsics"])
        width, height = (int(v) for v in cam["resolution"])
        coeffs = tuple(float(v) for v in cam.get("distortion_coeffs", ()))
        model = str(cam.get("distortion_model", "radtan"))
        T_cam_imu = np.array(cam.get("T_cam_imu", np.eye(4)), np.float64).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(path, f"Kalibr entry '{camera}' needs intrinsics [fu, fv, pu, pv], resolution [w, h], "
                              f"distortion_coeffs, distortion_model and T_cam_imu ({type(exc).__name__}: {exc})") from None
    if str(cam.get("camera_model", "pinhole")) != "pinhole":
        raise DataError(path, f"camera_model '{cam.get('camera_model')}' is not supported (pinhole)")
    if model not in ("radtan", "radial-tangential", "equidistant", "none"):
        raise DataError(path, f"distortion_model '{model}' is not supported (radtan or equidistant)")
    raw = PinholeCamera(width, height, fx, fy, cx, cy, coeffs if model != "none" else ())
    check = RotationCheck(str(path))
    T_cam_imu = check.pose(T_cam_imu, path, what="T_cam_imu", hint=f" (entry '{camera}')")
    check.report()
    return raw, np.linalg.inv(T_cam_imu), "equidistant" if model == "equidistant" else "radial-tangential"


class RosbagDataset(Dataset):
    """Frames of one image topic of a ROS bag, with its IMU and ground-truth topics."""

    name = "rosbag"

    def __init__(self, config: RosbagConfig) -> None:
        self.config = cfg = as_config(config, RosbagConfig)
        text = str(cfg.path) if cfg.path is not None else ""
        if text in ("", "???"):
            raise DataError("<dataset.path>", f"no bag given; set dataset.path=/path/to/recording.bag "
                                              f"(expected: {LAYOUT})")
        self.path = path = Path(text).expanduser()
        if not path.exists():
            raise DataError(path, f"bag not found; expected {LAYOUT}")
        if cfg.time not in ("header", "bag"):
            raise DataError(path, f"time must be header or bag, not '{cfg.time}'")
        self.skips = SkipCounter(f"rosbag {path}")
        with self._reader() as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            self._ros2 = bool(getattr(reader, "is2", False))
            image_conns = self._connections(reader, cfg.image_topic, topics, "image_topic")
            self._image_type = image_conns[0].msgtype
            if not (self._image_type.endswith("/Image") or self._image_type.endswith("CompressedImage")):
                raise DataError(path, f"image_topic {cfg.image_topic} is {self._image_type}, not "
                                      f"sensor_msgs/Image or CompressedImage")
            stamps = []
            for position, (conn, bag_ns, raw) in enumerate(reader.messages(connections=image_conns)):
                stamp = _header_ns(raw, self._ros2) if cfg.time == "header" else bag_ns
                stamps.append((int(stamp if stamp is not None else bag_ns), position))
            if not stamps:
                raise DataError(path, f"image_topic {cfg.image_topic} holds no messages")
            raw_camera, body_T_cam, model = self._camera(reader, topics)
            self.imu, noise, body_T_imu = self._imu(reader, topics)
            gt = self._groundtruth(reader, topics, body_T_cam)
        stamps.sort()
        times = np.array([s for s, _ in stamps], np.int64)
        keep = np.ones(len(times), bool)
        keep[1:] = np.diff(times) > 0
        if not keep.all():
            self.skips.add(f"repeated timestamp on {cfg.image_topic}", path, int((~keep).sum()))
        chosen = select_frames([s for s, k in zip(stamps, keep) if k], cfg)
        if not chosen:
            raise DataError(path, "the start/stride/max_frames selection is empty")
        self._times = np.array([s for s, _ in chosen], np.int64)
        self._positions = {p: t for t, p in chosen}
        self._gt_poses: list[Optional[np.ndarray]] = [None] * len(chosen)
        if gt is not None:
            self._gt_poses = interpolate_poses(self._times, gt[0], gt[1],
                                               int(round(cfg.groundtruth_max_gap_s * 1e9)))
        self.undistorter = None
        camera = raw_camera.undistorted()
        if cfg.undistort and any(raw_camera.distortion):
            self.undistorter = Undistorter(raw_camera, model)
        elif not cfg.undistort:
            camera = raw_camera
        imu_T_cam = np.linalg.inv(body_T_imu) @ body_T_cam
        self._rig = SensorRig(camera=camera, imu_T_cam=imu_T_cam,
                              imu_noise=noise if self.imu is not None else None)

    # --- build helpers -------------------------------------------------------------------
    def _reader(self):
        return open_bag(self.path)

    def _connections(self, reader, topic: str, topics: dict, option: str):
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
            raise DataError(self.path, f"no topic {topic} (dataset.{option}); the bag has: {listing}")
        return conns

    def _camera(self, reader, topics) -> tuple[PinholeCamera, np.ndarray, str]:
        cfg = self.config
        if cfg.calibration:
            return read_camera_calibration(Path(cfg.calibration).expanduser(), cfg.calibration_camera)
        if cfg.camera_info_topic:
            conns = self._connections(reader, cfg.camera_info_topic, topics, "camera_info_topic")
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                K = np.array(getattr(msg, "k", getattr(msg, "K", None)), np.float64).reshape(3, 3)
                d = tuple(float(x) for x in getattr(msg, "d", getattr(msg, "D", ())))
                model = str(msg.distortion_model)
                if model not in ("plumb_bob", "rational_polynomial", "equidistant", ""):
                    raise DataError(self.path, f"camera info distortion model '{model}' is not supported "
                                               f"(plumb_bob, rational_polynomial, equidistant)")
                camera = PinholeCamera.from_K(K, int(msg.width), int(msg.height), d if any(d) else ())
                return camera, np.eye(4), "equidistant" if model == "equidistant" else "radial-tangential"
            raise DataError(self.path, f"camera_info_topic {cfg.camera_info_topic} holds no messages")
        raise DataError(self.path, "no intrinsics: set dataset.calibration=<cam0/sensor.yaml> (EuRoC, Kalibr) "
                                   "or dataset.camera_info_topic=<sensor_msgs/CameraInfo topic>")

    def _imu(self, reader, topics) -> tuple[Optional[ImuStream], Optional[ImuNoise], np.ndarray]:
        cfg = self.config
        noise, body_T_imu = ImuNoise(), np.eye(4)
        if cfg.imu_calibration:
            from smapkit.datasets.euroc import read_imu_calibration

            noise, body_T_imu = read_imu_calibration(Path(cfg.imu_calibration).expanduser())
        if not cfg.imu_topic:
            return None, None, body_T_imu
        if cfg.imu_topic not in topics:
            log.warning("rosbag %s: no IMU topic %s; running without IMU", self.path, cfg.imu_topic)
            return None, None, body_T_imu
        rows = []
        for conn, bag_ns, raw in reader.messages(connections=self._connections(reader, cfg.imu_topic, topics,
                                                                                "imu_topic")):
            msg = reader.deserialize(raw, conn.msgtype)
            t = _stamp_ns(msg.header) if cfg.time == "header" else bag_ns
            w, a = msg.angular_velocity, msg.linear_acceleration
            rows.append((t, w.x, w.y, w.z, a.x, a.y, a.z))
        if not rows:
            return None, None, body_T_imu
        rows.sort(key=lambda r: r[0])
        times = np.array([r[0] for r in rows], np.int64)
        values = np.array([r[1:] for r in rows], np.float64)
        keep = np.isfinite(values).all(axis=1)
        keep[1:] &= np.diff(times) > 0
        if not keep.all():
            self.skips.add(f"NaN/inf or repeated IMU message on {cfg.imu_topic}", self.path, int((~keep).sum()))
        stream = ImuStream(times[keep], values[keep, :3].copy(), values[keep, 3:].copy())
        if not cfg.imu_calibration:
            noise = ImuNoise(rate_hz=stream.rate_hz or 200.0)
        return stream, noise, body_T_imu

    def _groundtruth(self, reader, topics, body_T_cam) -> Optional[tuple[np.ndarray, np.ndarray]]:
        cfg = self.config
        if not cfg.groundtruth_topic:
            return None
        conns = self._connections(reader, cfg.groundtruth_topic, topics, "groundtruth_topic")
        rows = []
        for conn, bag_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            t, q = _pose_of(msg, conn.msgtype, f"{self.path}:{cfg.groundtruth_topic}")
            stamp = _stamp_ns(msg.header) if cfg.time == "header" else bag_ns
            rows.append((stamp, t, q))
        rows = [r for r in sorted(rows, key=lambda r: r[0]) if np.isfinite(r[1]).all() and np.isfinite(r[2]).all()]
        if not rows:
            return None
        times = np.array([r[0] for r in rows], np.int64)
        keep = np.ones(len(times), bool)
        keep[1:] = np.diff(times) > 0
        where = f"{self.path}:{cfg.groundtruth_topic}"
        check = RotationCheck(where)
        quaternions = check.quaternions(np.array([r[2] for r in rows])[keep], where)
        check.report()
        poses = poses_from_tq(np.array([r[1] for r in rows])[keep], quaternions)
        if not cfg.groundtruth_is_camera:
            poses = poses @ body_T_cam
        return times[keep], poses

    # --- the Dataset interface -------------------------------------------------------
    @property
    def rig(self) -> SensorRig:
        return self._rig

    def __len__(self) -> int:
        return len(self._times)

    @property
    def skipped(self) -> dict[str, int]:
        return dict(self.skips.counts)

    @property
    def timestamps_ns(self) -> np.ndarray:
        return self._times.copy()

    def groundtruth_trajectory(self):
        have = [(t, p) for t, p in zip(self._times, self._gt_poses) if p is not None]
        if not have:
            return None
        return np.array([t for t, _ in have], np.int64), np.stack([p for _, p in have])

    def __iter__(self) -> Iterator[Frame]:
        cam = self._rig.camera
        pose_of = dict(zip(self._times.tolist(), self._gt_poses))
        index, prev_ns = 0, None
        with self._reader() as reader:
            conns = [c for c in reader.connections if c.topic == self.config.image_topic]
            for position, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
                if position not in self._positions:
                    continue
                ts = self._positions[position]
                where = f"{self.path}:{self.config.image_topic}[{position}]"
                try:
                    image = decode_image(reader.deserialize(raw, conn.msgtype), conn.msgtype, where)
                except DataError:
                    if self._image_type.endswith("CompressedImage"):
                        self.skips.add("undecodable compressed image (frame skipped)", where)
                        continue
                    raise
                if image.shape[:2] != (cam.height, cam.width):
                    raise DataError(where, f"image is {image.shape[1]}x{image.shape[0]} but the calibration says "
                                           f"{cam.width}x{cam.height}")
                if self.undistorter is not None:
                    image = self.undistorter.image(image)
                imu = self.imu.between(prev_ns, ts) if (self.imu is not None and prev_ns is not None) else ()
                pose = pose_of.get(ts)
                yield Frame(index=index, timestamp_ns=int(ts), image=image, camera=cam, imu=imu,
                            gt_world_T_cam=None if pose is None else pose.copy())
                prev_ns = ts
                index += 1


SPEC = PluginSpec(name="rosbag", config=RosbagConfig,
                  description="ROS 1 / ROS 2 bag (rosbags): image, IMU, camera-info and ground-truth topics",
                  target=RosbagDataset)
