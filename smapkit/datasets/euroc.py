"""EuRoC MAV (ASL layout) loader; also reads smapkit's synthetic sequences.

Layout under ``path`` (the folder holding ``mav0``, or ``mav0`` itself)::

    mav0/cam0/data.csv                 #timestamp [ns],filename
    mav0/cam0/data/<t>.png             8-bit gray (real) or RGB (synthetic)
    mav0/cam0/sensor.yaml              T_BS, resolution, intrinsics, distortion (required)
    mav0/imu0/data.csv, sensor.yaml    optional: t, gyro xyz [rad/s], accel xyz [m/s^2]; noise
    mav0/state_groundtruth_estimate0/data.csv   optional: body poses (t, p xyz, q wxyz, ...)
    mav0/depth0/data/<t>.png           optional: uint16 mm depth of cam0 (smapkit's synthetic
                                       sequences), with depth0/sensor.yaml
    mav0/pointcloud0/data.ply          optional: ground-truth points or mesh

Images are undistorted (radial-tangential, or equidistant) to the same K with a map built
once. Ground truth of the camera is ``world_T_body @ T_BS``; a ``groundtruth_file`` of camera
poses (``t[ns], px, py, pz, qw, qx, qy, qz`` of ``T_W_cam``, comma or space separated, such as
``V101_cam0_groundtruth.txt``) replaces the body ground truth.

Depth maps ``depth0/data/<stem>.png`` take the name of the cam0 image. When
``depth0/sensor.yaml`` lists non-zero distortion coefficients they lie on cam0's raw (distorted)
grid and are undistorted with the image's map (nearest neighbour); otherwise (or without the
file) they lie on the undistorted grid, as smapkit's synthetic sequences write them, and are
used as they are (with ``undistort=false`` on a distorted camera they are then not loaded).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from smapkit.datasets.base import (DatasetConfig, FrameRecord, RecordDataset, SkipCounter, as_config,
                                   dataset_root, drop_missing_depth, existing_images, log, require_file,
                                   select_frames)
from smapkit.datasets.depth import first_depth_check
from smapkit.datasets.images import Undistorter
from smapkit.datasets.imu import ImuStream, imu_from_table
from smapkit.datasets.points import ground_truth_points
from smapkit.datasets.poses import RotationCheck, interpolate_poses, read_pose_table
from smapkit.datasets.tables import increasing, read_table
from smapkit.core.errors import DataError
from smapkit.core.interfaces import PluginSpec
from smapkit.core.types import ImuNoise, PinholeCamera, SensorRig

LAYOUT = ("<path>/mav0/cam0/data.csv, mav0/cam0/data/<t>.png and mav0/cam0/sensor.yaml; optional "
          "mav0/imu0/{data.csv,sensor.yaml}, mav0/state_groundtruth_estimate0/data.csv, "
          "mav0/depth0/data/<t>.png, mav0/pointcloud0/data.ply")


@dataclass
class EurocConfig(DatasetConfig):
    """EuRoC MAV dataset in the ASL folder layout."""

    camera: str = "cam0"                  # camera folder under mav0
    undistort: bool = True                # undistort images to the same K (else raw images, camera keeps distortion)
    use_imu: bool = True                  # read mav0/imu0 when it exists
    groundtruth_file: Optional[str] = None  # camera-pose file (T_W_cam, EuRoC columns) instead of the body ground truth; relative to path
    groundtruth_max_gap_s: float = 0.1    # no ground truth across gaps longer than this
    depth_max_m: Optional[float] = None   # ground-truth depth beyond this is set to 0
    check_depth_units: bool = True        # refuse depth maps whose median is implausible in millimetres


def read_euroc_yaml(path: Path) -> dict:
    """A EuRoC ``sensor.yaml`` (its ``%YAML:1.0`` directive, which PyYAML rejects, stripped)."""
    import yaml

    text = require_file(path, "sensor calibration (sensor.yaml)").read_text(errors="replace")
    lines = text.splitlines()
    if lines and lines[0].startswith("%YAML"):
        lines = lines[1:]
    try:
        data = yaml.safe_load("\n".join(lines))
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise DataError(path, f"not valid YAML: {str(exc).splitlines()[0]}",
                        line=None if line is None else line + 2) from None
    if not isinstance(data, dict):
        raise DataError(path, "expected a mapping of calibration fields")
    return data


def _field(data: dict, key: str, path: Path, length: int | None = None):
    if key not in data:
        raise DataError(path, f"calibration field '{key}' is missing")
    value = data[key]
    if isinstance(value, dict) and "data" in value:
        value = value["data"]
    if length is not None and (not isinstance(value, (list, tuple)) or len(value) != length):
        raise DataError(path, f"calibration field '{key}' must have {length} numbers")
    return value


def _T_BS(data: dict, path: Path) -> np.ndarray:
    """``T_BS`` as a rigid transform (rotation re-orthonormalised within the tolerance of
    :class:`RotationCheck`, DataError beyond)."""
    T = np.array(_field(data, "T_BS", path, 16), np.float64).reshape(4, 4)
    check = RotationCheck(str(path))
    T = check.pose(T, path, what="T_BS")
    check.report()
    return T


def read_euroc_camera(path: Path) -> tuple[PinholeCamera, np.ndarray, str]:
    """``cam*/sensor.yaml`` -> (raw camera with distortion, body_T_cam, distortion model)."""
    data = read_euroc_yaml(path)
    width, height = _field(data, "resolution", path, 2)
    fx, fy, cx, cy = _field(data, "intrinsics", path, 4)
    model = str(data.get("distortion_model", "radial-tangential"))
    coeffs = tuple(float(c) for c in data.get("distortion_coefficients", ()))
    if model not in ("radial-tangential", "radtan", "equidistant", "none"):
        raise DataError(path, f"distortion_model '{model}' is not supported (radial-tangential or "
                              f"equidistant)")
    if str(data.get("camera_model", "pinhole")) != "pinhole":
        raise DataError(path, f"camera_model '{data.get('camera_model')}' is not supported (pinhole)")
    camera = PinholeCamera(int(width), int(height), float(fx), float(fy), float(cx), float(cy),
                           coeffs if model != "none" else ())
    return camera, _T_BS(data, path), "equidistant" if model == "equidistant" else "radial-tangential"


def read_imu_calibration(path: Path) -> tuple[ImuNoise, np.ndarray]:
    """``imu0/sensor.yaml`` -> (noise densities, body_T_imu)."""
    data = read_euroc_yaml(path)
    keys = ("gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
            "accelerometer_random_walk")
    values = [float(_field(data, k, path)) for k in keys]
    rate = float(data.get("rate_hz", 200.0))
    body_T_imu = _T_BS(data, path) if "T_BS" in data else np.eye(4)
    return ImuNoise(*values, rate_hz=rate), body_T_imu


def _delimiter(path: Path) -> str | None:
    """``","`` when the file's first data line has a comma, else whitespace."""
    for line in require_file(path, "file").open(errors="replace"):
        if line.strip() and not line.lstrip().startswith("#"):
            return "," if "," in line else None
    return None


def read_euroc_imu(path: Path, skips: SkipCounter) -> ImuStream:
    """``imu0/data.csv`` (t [ns], gyro xyz, accel xyz) -> :class:`ImuStream`."""
    table = read_table(path, 7, skips, delimiter=_delimiter(path))
    return imu_from_table(table, "ns", (1, 2, 3), (4, 5, 6), skips)


def read_euroc_poses(path: Path, skips: SkipCounter) -> tuple[np.ndarray, np.ndarray]:
    """EuRoC pose rows ``t [ns], px, py, pz, qw, qx, qy, qz[, ...]`` -> (timestamps_ns, poses)."""
    return read_pose_table(path, skips, "ns", [4, 5, 6, 3], delimiter=_delimiter(path))


def mav0_folder(root: Path) -> Path:
    if (root / "mav0").is_dir():
        return root / "mav0"
    if root.name == "mav0":
        return root
    raise DataError(root, f"no mav0 folder; expected layout: {LAYOUT}")


class EurocDataset(RecordDataset):
    """EuRoC ASL sequence: undistorted camera frames, IMU, and any ground truth."""

    name = "euroc"

    def __init__(self, config: EurocConfig) -> None:
        self.config = cfg = as_config(config, EurocConfig)
        root = dataset_root(cfg, LAYOUT)
        self.mav0 = mav0 = mav0_folder(root)
        skips = SkipCounter(f"euroc {root}")
        cam_dir = mav0 / cfg.camera
        index = require_file(cam_dir / "data.csv", f"image index of {cfg.camera}; expected layout: {LAYOUT}")
        raw_camera, body_T_cam, model = read_euroc_camera(cam_dir / "sensor.yaml")

        table = read_table(index, 2, skips, delimiter=_delimiter(index))
        times = table.times_ns(0, "ns")
        keep = increasing(times, table, skips)
        table, times = table.subset(keep), times[keep]
        names = [row[1] for row in table.rows]

        depth_dir = mav0 / "depth0" / "data"
        records = [FrameRecord(int(t), cam_dir / "data" / name,
                               depth_dir / (Path(name).stem + ".png") if depth_dir.is_dir() else None)
                   for t, name in zip(times, names)]
        records = existing_images(select_frames(records, cfg), skips)
        drop_missing_depth(records, skips)
        if cfg.check_depth_units:
            first_depth_check([r.depth_path for r in records], 1e-3, "millimetres")

        # IMU
        imu, noise, body_T_imu = None, None, np.eye(4)
        imu_csv = mav0 / "imu0" / "data.csv"
        if cfg.use_imu and imu_csv.is_file():
            noise, body_T_imu = read_imu_calibration(mav0 / "imu0" / "sensor.yaml")
            imu = read_euroc_imu(imu_csv, skips)
        imu_T_cam = np.linalg.inv(body_T_imu) @ body_T_cam

        # ground truth of the camera
        gt = self._groundtruth(root, mav0, body_T_cam, skips)
        if gt is not None:
            gt_times, gt_world_T_cam = gt
            max_gap = int(round(cfg.groundtruth_max_gap_s * 1e9))
            poses = interpolate_poses(np.array([r.timestamp_ns for r in records], np.int64),
                                      gt_times, gt_world_T_cam, max_gap)
            for r, pose in zip(records, poses):
                r.gt_world_T_cam = pose

        depth_raw_grid = self._depth_on_raw_grid(mav0, raw_camera)

        undistorter = None
        camera = raw_camera
        if cfg.undistort and raw_camera.distortion and any(raw_camera.distortion):
            undistorter = Undistorter(raw_camera, model)
            camera = undistorter.camera
        elif cfg.undistort:
            camera = raw_camera.undistorted()
        elif model == "equidistant":
            raise DataError(cam_dir / "sensor.yaml", "equidistant images need undistort=true (frames "
                                                     "carry radial-tangential coefficients only)")
        if undistorter is None and camera.distortion and not depth_raw_grid and depth_dir.is_dir():
            log.warning("euroc %s: depth0 lies on the undistorted grid but undistort=false; frames "
                        "carry no depth", root)
            for r in records:
                r.depth_path = None
        rig = SensorRig(camera=camera, imu_T_cam=imu_T_cam, imu_noise=noise if imu is not None else None)
        self._init_stream(rig, records, skips, imu=imu, undistorter=undistorter, depth_scale=1e-3,
                          depth_max_m=cfg.depth_max_m, undistort_depth=depth_raw_grid)
        self._points_path = mav0 / "pointcloud0" / "data.ply"
        self._points: Optional[np.ndarray] = None

    @staticmethod
    def _depth_on_raw_grid(mav0: Path, raw_camera: PinholeCamera) -> bool:
        """Whether depth0 lies on the raw (distorted) cam0 grid; checks its size and intrinsics."""
        path = mav0 / "depth0" / "sensor.yaml"
        if not path.is_file():
            return False
        depth_camera, _, _ = read_euroc_camera(path)
        same = (depth_camera.width, depth_camera.height) == (raw_camera.width, raw_camera.height) and \
            np.allclose([depth_camera.fx, depth_camera.fy, depth_camera.cx, depth_camera.cy],
                        [raw_camera.fx, raw_camera.fy, raw_camera.cx, raw_camera.cy], rtol=1e-6, atol=1e-6)
        if not same:
            raise DataError(path, "depth0's resolution or intrinsics differ from the camera's; "
                                  "depth must be registered to the camera")
        return any(depth_camera.distortion)

    def _groundtruth(self, root: Path, mav0: Path, body_T_cam: np.ndarray,
                     skips: SkipCounter) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """(timestamps_ns, world_T_cam) of the ground truth, or None when there is none."""
        if self.config.groundtruth_file:
            path = Path(self.config.groundtruth_file).expanduser()
            path = path if path.is_absolute() else root / path
            require_file(path, "ground-truth file (groundtruth_file)")
            return read_euroc_poses(path, skips)
        for folder in ("state_groundtruth_estimate0", "gt0"):
            path = mav0 / folder / "data.csv"
            if path.is_file():
                times, world_T_body = read_euroc_poses(path, skips)
                return times, world_T_body @ body_T_cam
        return None

    def groundtruth_points(self) -> Optional[np.ndarray]:
        """Points of ``mav0/pointcloud0/data.ply`` (sampled on it when it is a mesh), or None."""
        if self._points is None and self._points_path.is_file():
            self._points = ground_truth_points(self._points_path)
        return self._points


SPEC = PluginSpec(name="euroc", config=EurocConfig,
                  description="EuRoC MAV sequence (ASL layout), undistorted, with IMU and ground truth",
                  target=EurocDataset)
