"""TUM RGB-D benchmark loader.

Layout under ``path`` (one extracted sequence, e.g. ``rgbd_dataset_freiburg1_xyz``)::

    rgb.txt            timestamp[s] rgb/<t>.png
    depth.txt          timestamp[s] depth/<t>.png      uint16, 5000 units per metre
    groundtruth.txt    optional: t[s] tx ty tz qx qy qz qw of the colour camera (camera-to-world)
    accelerometer.txt  optional: t[s] ax ay az (the Kinect's accelerometer)

Every RGB frame is a frame of the stream; its depth is the depth image nearest in time within
``max_time_diff_s`` (0.02 s, as the benchmark's ``associate.py``); a frame without one is kept
without depth and counted in ``skipped``. Ground truth is interpolated to the RGB timestamp
(linear position, slerp) across gaps up to ``groundtruth_max_gap_s``.

Intrinsics: ``intrinsics=auto`` takes the published calibration of the sensor named in the
folder (``freiburg1``/``fr1``, ``freiburg2``, ``freiburg3``) and falls back to ``fr1``; ``ros``
is the ROS default (525, 525, 319.5, 239.5) with which the depth was registered; ``custom``
uses the ``fx fy cx cy k1 k2 p1 p2 k3`` fields. With ``undistort`` the colour image and its
registered depth are undistorted with one map (depth by nearest neighbour).

The Kinect has no gyroscope, so frames carry no IMU samples; :meth:`TumDataset.accelerometer`
gives the accelerometer readings.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from smapkit.datasets.base import (DatasetConfig, FrameRecord, RecordDataset, SkipCounter, as_config,
                                   dataset_root, drop_missing_depth, existing_images, log, require_file,
                                   select_frames)
from smapkit.datasets.depth import first_depth_check
from smapkit.datasets.images import Undistorter, image_size
from smapkit.datasets.poses import interpolate_poses, read_pose_table
from smapkit.datasets.tables import (finite_rows, increasing, nearest_within, read_table,
                                     read_timestamped_files)
from smapkit.core.errors import DataError
from smapkit.core.interfaces import PluginSpec
from smapkit.core.types import PinholeCamera, SensorRig

LAYOUT = ("<path>/rgb.txt and depth.txt (timestamp[s] filename), rgb/ and depth/ PNGs; optional "
          "groundtruth.txt (t tx ty tz qx qy qz qw), accelerometer.txt")

#: published calibrations (fx, fy, cx, cy, (k1, k2, p1, p2, k3)) of the TUM RGB-D sensors
TUM_INTRINSICS = {
    "fr1": (517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "fr2": (520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "fr3": (535.4, 539.2, 320.1, 247.6, ()),
    "ros": (525.0, 525.0, 319.5, 239.5, ()),
}

#: depth PNG units per metre of TUM RGB-D and ETH3D
TUM_DEPTH_FACTOR = 5000.0


@dataclass
class TumConfig(DatasetConfig):
    """TUM RGB-D sequence (rgb.txt, depth.txt, groundtruth.txt)."""

    intrinsics: str = "auto"              # auto (from the folder name), fr1, fr2, fr3, ros or custom
    undistort: bool = True                # undistort colour and depth with the calibration's coefficients
    fx: Optional[float] = None            # custom intrinsics (intrinsics=custom)
    fy: Optional[float] = None
    cx: Optional[float] = None
    cy: Optional[float] = None
    k1: float = 0.0                       # custom radial-tangential coefficients
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    max_time_diff_s: float = 0.02         # colour-depth association tolerance
    groundtruth_max_gap_s: float = 0.1    # no ground truth across gaps longer than this
    depth_max_m: Optional[float] = None   # ground-truth depth beyond this is set to 0
    check_depth_units: bool = True        # refuse depth maps whose median is implausible in 1/5000 m


def tum_intrinsics(cfg: TumConfig, root: Path) -> tuple[float, float, float, float, tuple]:
    """(fx, fy, cx, cy, distortion) chosen by ``cfg.intrinsics``."""
    choice = cfg.intrinsics.lower()
    if choice == "custom":
        if None in (cfg.fx, cfg.fy, cfg.cx, cfg.cy):
            raise DataError(root, "intrinsics=custom needs fx, fy, cx and cy")
        coeffs = (cfg.k1, cfg.k2, cfg.p1, cfg.p2, cfg.k3)
        return cfg.fx, cfg.fy, cfg.cx, cfg.cy, coeffs if any(coeffs) else ()
    if choice == "auto":
        match = re.search(r"(?:freiburg|fr)([123])", str(root.resolve()).lower())
        if match:
            choice = f"fr{match.group(1)}"
        else:
            choice = "fr1"
            log.warning("tum %s: the folder name does not say freiburg1/2/3; using the fr1 "
                        "calibration (set dataset.intrinsics to choose)", root)
    if choice not in TUM_INTRINSICS:
        raise DataError(root, f"unknown intrinsics '{cfg.intrinsics}'; choose auto, "
                              f"{', '.join(TUM_INTRINSICS)} or custom")
    return TUM_INTRINSICS[choice]


def rgbd_records(root: Path, skips: SkipCounter, config, tolerance_s: float,
                 gt: Optional[tuple[np.ndarray, np.ndarray]], gt_max_gap_s: float) -> list[FrameRecord]:
    """Selected frame records of a TUM-format RGB-D folder (rgb.txt, depth.txt) with the nearest
    depth within ``tolerance_s`` and interpolated ground truth; listed images that are missing
    are dropped (counted)."""
    rgb_index = require_file(root / "rgb.txt", f"colour index; expected layout: {LAYOUT}")
    times, names, _ = read_timestamped_files(rgb_index, skips)
    records = [FrameRecord(int(t), root / n) for t, n in zip(times, names)]
    depth_index = root / "depth.txt"
    if depth_index.is_file():
        d_times, d_names, _ = read_timestamped_files(depth_index, skips)
        match = nearest_within(times, d_times, int(round(tolerance_s * 1e9)))
        for r, m in zip(records, match):
            r.depth_path = root / d_names[m] if m >= 0 else None
    if gt is not None:
        poses = interpolate_poses(times, gt[0], gt[1], int(round(gt_max_gap_s * 1e9)))
        for r, pose in zip(records, poses):
            r.gt_world_T_cam = pose
    records = existing_images(select_frames(records, config), skips)
    if depth_index.is_file():
        unmatched = sum(r.depth_path is None for r in records)
        skips.add(f"no depth within {tolerance_s} s (frame kept without depth)", depth_index, unmatched)
    return records


def read_rgbd_folder(root: Path, cfg, skips: SkipCounter
                     ) -> tuple[Optional[tuple[np.ndarray, np.ndarray]], list[FrameRecord]]:
    """Ground truth (``groundtruth.txt``, when present) and the selected frame records of a
    TUM-format RGB-D folder, with frames lacking depth dropped and the depth units checked.
    ``cfg`` needs ``max_time_diff_s``, ``groundtruth_max_gap_s`` and ``check_depth_units``."""
    gt_path = root / "groundtruth.txt"
    gt = read_pose_table(gt_path, skips, "s", [3, 4, 5, 6]) if gt_path.is_file() else None
    records = rgbd_records(root, skips, cfg, cfg.max_time_diff_s, gt, cfg.groundtruth_max_gap_s)
    drop_missing_depth(records, skips)
    if not records:
        raise DataError(root / "rgb.txt", "no frames to read (all listed images missing, or the "
                                          "selection start/stride/max_frames is empty)")
    if cfg.check_depth_units:
        first_depth_check([r.depth_path for r in records], 1.0 / TUM_DEPTH_FACTOR, "1/5000 m")
    return gt, records


class TumDataset(RecordDataset):
    """TUM RGB-D sequence: colour frames with registered depth and ground truth."""

    name = "tum"

    def __init__(self, config: TumConfig) -> None:
        self.config = cfg = as_config(config, TumConfig)
        self.root = root = dataset_root(cfg, LAYOUT)
        skips = SkipCounter(f"tum {root}")
        gt, records = read_rgbd_folder(root, cfg, skips)

        fx, fy, cx, cy, coeffs = tum_intrinsics(cfg, root)
        height, width = image_size([r.image_path for r in records])
        raw = PinholeCamera(width, height, fx, fy, cx, cy, tuple(coeffs))
        undistorter = Undistorter(raw) if cfg.undistort and raw.distortion else None
        camera = undistorter.camera if undistorter else (raw.undistorted() if cfg.undistort else raw)
        self._init_stream(SensorRig(camera=camera), records, skips, undistorter=undistorter,
                          depth_scale=1.0 / TUM_DEPTH_FACTOR, depth_max_m=cfg.depth_max_m)

    def accelerometer(self) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """``(timestamps_ns (N,), accel (N, 3))`` of ``accelerometer.txt``, or None."""
        path = self.root / "accelerometer.txt"
        if not path.is_file():
            return None
        table = read_table(path, 4, self.skips)
        times = table.times_ns(0, "s")
        values = table.floats((1, 2, 3))
        keep = finite_rows(values, table, self.skips)
        table, times, values = table.subset(keep), times[keep], values[keep]
        keep = increasing(times, table, self.skips)
        return times[keep], values[keep]


SPEC = PluginSpec(name="tum", config=TumConfig,
                  description="TUM RGB-D sequence (rgb.txt, depth.txt, groundtruth.txt)",
                  target=TumDataset)
