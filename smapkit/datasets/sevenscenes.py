"""Microsoft 7-Scenes loader.

Layout: ``path`` is one sequence folder, or a scene folder together with ``sequence``::

    <scene>/seq-XX/frame-XXXXXX.color.png   640x480 RGB
    <scene>/seq-XX/frame-XXXXXX.depth.png   uint16 millimetres, 65535 (and 0) = invalid
    <scene>/seq-XX/frame-XXXXXX.pose.txt    4x4 camera-to-world

Two cameras. The colour images get fx = fy = 525, cx = 320, cy = 240 (``fx fy cx cy``), the
Kinect's colour camera as in DeepVideoMVS' 7-Scenes export, the protocol SimpleRecon and
SimpleMapping report on. The depth maps come from the Kinect's depth (IR) camera, fx = fy =
585, cx = 320, cy = 240 (``depth_fx depth_fy depth_cx depth_cy``), the intrinsics 7-Scenes
publishes. The dataset gives both the same pose and no extrinsic between them, so the loader
treats them as one centre with two intrinsics: each depth map is resampled into the colour
camera (a pure intrinsics remap, nearest neighbour: :class:`~smapkit.datasets.depth.DepthToColour`),
and ``Frame.gt_depth`` lies on the colour image's grid, where MVS depth is scored and the
reference mesh is fused (``dataset.depth_camera`` is the 585 camera). The colour view is the
wider one: a border of about 33 px (left, right) and 25 px (top, bottom) has no depth. Known
misregistration: the real cameras sit a few centimetres apart and their calibration is not
published, so depth edges may still lie a few pixels off colour edges. Setting the depth
intrinsics equal to the colour ones pairs the images pixel by pixel (this loader's behaviour
before, with 585 for both).

Pose files are orthonormal only to about 4e-4 (redkitchen seq-01: max |RᵀR - I| 3.8e-4): their
rotations are re-orthonormalised and reported once (:class:`~smapkit.datasets.poses.RotationCheck`);
one far from rigid is a DataError. Timestamps: frame N at ``N / fps`` s (``fps`` 30, the
Kinect's rate). A frame without a readable pose is skipped.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from smapkit.datasets.base import (DatasetConfig, FrameRecord, RecordDataset, SkipCounter, as_config,
                                   dataset_root, existing_images, select_frames)
from smapkit.datasets.depth import first_depth_check
from smapkit.datasets.images import image_size
from smapkit.datasets.poses import RotationCheck
from smapkit.datasets.scannet import read_pose_file
from smapkit.core.errors import DataError
from smapkit.core.interfaces import PluginSpec
from smapkit.core.types import PinholeCamera, SensorRig

LAYOUT = ("<scene>/seq-XX/frame-XXXXXX.color.png, .depth.png (mm, 65535 invalid), .pose.txt "
          "(4x4 camera-to-world); path = the seq-XX folder, or the scene folder with sequence=seq-XX")

#: 7-Scenes depth value meaning "no measurement"
INVALID_DEPTH = 65535


@dataclass
class SevenScenesConfig(DatasetConfig):
    """7-Scenes sequence (frame-XXXXXX.color.png / .depth.png / .pose.txt)."""

    sequence: Optional[str] = None        # seq-XX folder under path (when path is the scene folder)
    fx: float = 525.0                     # colour camera (DeepVideoMVS' 7-Scenes export)
    fy: float = 525.0
    cx: float = 320.0
    cy: float = 240.0
    depth_fx: float = 585.0               # depth (IR) camera, 7-Scenes' published intrinsics;
    depth_fy: float = 585.0               # equal to fx..cy: depth paired with colour pixel by pixel
    depth_cx: float = 320.0
    depth_cy: float = 240.0
    fps: float = 30.0                     # frame rate for timestamps (the files have none)
    depth_max_m: Optional[float] = None   # ground-truth depth beyond this is set to 0
    check_depth_units: bool = True        # refuse depth maps whose median is implausible in millimetres


class SevenScenesDataset(RecordDataset):
    """One 7-Scenes sequence: colour, depth (mm) and camera-to-world poses."""

    name = "7scenes"

    def __init__(self, config: SevenScenesConfig) -> None:
        self.config = cfg = as_config(config, SevenScenesConfig)
        root = dataset_root(cfg, LAYOUT)
        folder = root / cfg.sequence if cfg.sequence else root
        if not folder.is_dir():
            raise DataError(folder, f"sequence folder not found; expected layout: {LAYOUT}")
        colors = sorted(folder.glob("frame-*.color.png"))
        if not colors:
            sequences = sorted(p.name for p in folder.glob("seq-*") if p.is_dir())
            hint = (f"; this looks like a scene folder: set sequence to one of {', '.join(sequences)}"
                    if sequences else "")
            raise DataError(folder, f"no frame-XXXXXX.color.png files{hint}; expected layout: {LAYOUT}")
        if cfg.fps <= 0:
            raise DataError(folder, "fps must be positive")
        skips = SkipCounter(f"7scenes {folder}")
        records = []
        for path in colors:
            stem = path.name[: -len(".color.png")]
            try:
                number = int(stem.split("-")[1])
            except (IndexError, ValueError):
                raise DataError(path, "expected a name frame-XXXXXX.color.png") from None
            depth = folder / f"{stem}.depth.png"
            records.append(FrameRecord(int(round(number * 1e9 / cfg.fps)), path,
                                       depth if depth.is_file() else None))
        records = existing_images(select_frames(records, cfg), skips)
        no_depth = sum(r.depth_path is None for r in records)
        if no_depth:
            skips.add("depth map missing (frame kept without depth)", folder, no_depth)
        kept = []
        check = RotationCheck(f"7scenes {folder}")
        for r in records:
            pose_path = folder / (r.image_path.name[: -len(".color.png")] + ".pose.txt")
            pose = read_pose_file(pose_path, check) if pose_path.is_file() else None
            if pose is None:
                skips.add("pose missing or invalid (frame skipped)", pose_path)
                continue
            r.gt_world_T_cam = pose
            kept.append(r)
        check.report()
        if not kept:
            raise DataError(folder, "no frames with a pose to read")
        if cfg.check_depth_units:
            first_depth_check([r.depth_path for r in kept], 1e-3, "millimetres", INVALID_DEPTH)
        height, width = image_size([r.image_path for r in kept])
        camera = PinholeCamera(width, height, cfg.fx, cfg.fy, cfg.cx, cfg.cy)
        depth_paths = [r.depth_path for r in kept if r.depth_path is not None]
        depth_h, depth_w = image_size(depth_paths) if depth_paths else (height, width)
        depth_camera = PinholeCamera(depth_w, depth_h, cfg.depth_fx, cfg.depth_fy, cfg.depth_cx, cfg.depth_cy)
        self._init_stream(SensorRig(camera=camera), kept, skips, depth_scale=1e-3,
                          depth_invalid=INVALID_DEPTH, depth_max_m=cfg.depth_max_m,
                          depth_camera=depth_camera)


SPEC = PluginSpec(name="7scenes", config=SevenScenesConfig,
                  description="Microsoft 7-Scenes sequence (colour, depth in mm, camera-to-world poses)",
                  target=SevenScenesDataset)
