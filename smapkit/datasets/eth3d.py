"""ETH3D SLAM benchmark loader (the TUM-like ``*_mono``/``*_rgbd`` downloads).

Layout under ``path`` (one sequence, e.g. ``cables_1``)::

    rgb.txt, depth.txt     timestamp[s] rgb/<t>.png / depth/<t>.png   (depth uint16, 5000 per metre)
    calibration.txt        fx fy cx cy           (of the undistorted images; required)
    groundtruth.txt        optional: t[s] tx ty tz qx qy qz qw (camera-to-world, TUM format)
    imu.txt                optional: t[s] and six IMU columns

Images are already undistorted. Colour and depth are associated by nearest timestamp within
``max_time_diff_s``; ground truth is interpolated to the colour timestamps.

IMU columns, assumed: ``timestamp gx gy gz ax ay az`` (rad/s, m/s^2), the order of ROS's
sensor_msgs/Imu (angular velocity before linear acceleration) from which the files are made.
This could not be checked against a real file here, so ``imu_columns=auto`` first reads a
header comment naming the columns, and otherwise checks that the last three columns look like
an accelerometer at rest (median norm 5-15 m/s^2) and the first three do not; when the
opposite holds it swaps them and warns. ``gyro_first`` / ``accel_first`` force an order.
The simple format carries no camera-IMU extrinsic: give it as a 4x4 ``imu_T_cam`` text file
(``imu_T_cam_file``), else the identity is used (with a warning).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from smapkit.datasets.base import (DatasetConfig, RecordDataset, SkipCounter, as_config, dataset_root, log,
                                   require_file)
from smapkit.datasets.images import image_size
from smapkit.datasets.imu import ImuStream, imu_from_table
from smapkit.datasets.poses import RotationCheck
from smapkit.datasets.tables import read_matrix, read_table
from smapkit.datasets.tum import TUM_DEPTH_FACTOR, read_rgbd_folder
from smapkit.core.errors import DataError
from smapkit.core.interfaces import PluginSpec
from smapkit.core.types import PinholeCamera, SensorRig

LAYOUT = ("<path>/rgb.txt, depth.txt (timestamp[s] filename), calibration.txt (fx fy cx cy); "
          "optional groundtruth.txt (TUM format), imu.txt (t gx gy gz ax ay az)")


@dataclass
class Eth3dConfig(DatasetConfig):
    """ETH3D SLAM sequence (TUM-like files plus calibration.txt and imu.txt)."""

    use_imu: bool = True                  # read imu.txt when it exists
    imu_columns: str = "auto"             # auto, gyro_first (t gx gy gz ax ay az) or accel_first
    imu_T_cam_file: Optional[str] = None  # 4x4 imu_T_cam text file, relative to path (default: identity)
    max_time_diff_s: float = 0.02         # colour-depth association tolerance
    groundtruth_max_gap_s: float = 0.1    # no ground truth across gaps longer than this
    depth_max_m: Optional[float] = None   # ground-truth depth beyond this is set to 0
    check_depth_units: bool = True        # refuse depth maps whose median is implausible in 1/5000 m


def read_calibration(path: Path) -> tuple[float, float, float, float]:
    """``calibration.txt``: ``fx fy cx cy`` on its first line."""
    text = require_file(path, f"calibration (fx fy cx cy); expected layout: {LAYOUT}").read_text()
    lines = [line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    try:
        values = [float(v) for v in lines[0].split()] if lines else []
    except ValueError:
        values = []
    if len(values) != 4 or values[0] <= 0 or values[1] <= 0:
        raise DataError(path, "expected one line 'fx fy cx cy' with positive focal lengths", line=1)
    return values[0], values[1], values[2], values[3]


def _header_order(path: Path) -> Optional[str]:
    """``gyro_first`` / ``accel_first`` when a comment line names the columns, else None."""
    for line in path.open(errors="replace"):
        if not line.lstrip().startswith("#"):
            break
        text = line.lower()
        gyro = min([i for i in (text.find("gyr"), text.find("angular"), text.find("omega")) if i >= 0],
                   default=-1)
        accel = min([i for i in (text.find("acc"), text.find("linear")) if i >= 0], default=-1)
        if gyro >= 0 and accel >= 0:
            return "gyro_first" if gyro < accel else "accel_first"
    return None


def read_eth3d_imu(path: Path, order: str, skips: SkipCounter) -> ImuStream:
    """``imu.txt`` -> :class:`ImuStream` with the column ``order`` (see the module docstring)."""
    table = read_table(path, 7, skips)
    if order not in ("auto", "gyro_first", "accel_first"):
        raise DataError(path, f"imu_columns must be auto, gyro_first or accel_first, not '{order}'")
    if order == "auto":
        order = _header_order(path) or "gyro_first"
        head = table.subset(np.arange(len(table)) < 2000).floats(range(1, 7))
        head = head[np.isfinite(head).all(axis=1)]
        first = float(np.median(np.linalg.norm(head[:, :3], axis=1))) if len(head) else 0.0
        last = float(np.median(np.linalg.norm(head[:, 3:], axis=1))) if len(head) else 0.0
        accel_like = lambda n: 5.0 <= n <= 15.0  # noqa: E731
        if order == "gyro_first" and accel_like(first) and not accel_like(last):
            log.warning("%s: columns 1-3 look like an accelerometer (median norm %.2f m/s^2), "
                        "reading them as accel (set imu_columns to force an order)", path, first)
            order = "accel_first"
    gyro, accel = ((1, 2, 3), (4, 5, 6)) if order == "gyro_first" else ((4, 5, 6), (1, 2, 3))
    return imu_from_table(table, "s", gyro, accel, skips)


class Eth3dDataset(RecordDataset):
    """ETH3D SLAM sequence: colour, depth, ground truth and IMU."""

    name = "eth3d"

    def __init__(self, config: Eth3dConfig) -> None:
        self.config = cfg = as_config(config, Eth3dConfig)
        root = dataset_root(cfg, LAYOUT)
        skips = SkipCounter(f"eth3d {root}")
        fx, fy, cx, cy = read_calibration(root / "calibration.txt")
        gt, records = read_rgbd_folder(root, cfg, skips)

        imu = None
        imu_T_cam = np.eye(4)
        imu_path = root / "imu.txt"
        if cfg.use_imu and imu_path.is_file():
            imu = read_eth3d_imu(imu_path, cfg.imu_columns, skips)
            if cfg.imu_T_cam_file:
                path = Path(cfg.imu_T_cam_file).expanduser()
                path = path if path.is_absolute() else root / path
                check = RotationCheck(str(path))
                imu_T_cam = check.pose(read_matrix(path, (4, 4), "4x4 imu_T_cam"), path, what="imu_T_cam")
                check.report()
            else:
                log.warning("eth3d %s: no imu_T_cam_file given; using the identity camera-IMU "
                            "extrinsic", root)
        height, width = image_size([r.image_path for r in records])
        rig = SensorRig(camera=PinholeCamera(width, height, fx, fy, cx, cy), imu_T_cam=imu_T_cam)
        self._init_stream(rig, records, skips, imu=imu, depth_scale=1.0 / TUM_DEPTH_FACTOR,
                          depth_max_m=cfg.depth_max_m)


SPEC = PluginSpec(name="eth3d", config=Eth3dConfig,
                  description="ETH3D SLAM sequence (rgb/depth/groundtruth/calibration/imu .txt)",
                  target=Eth3dDataset)
