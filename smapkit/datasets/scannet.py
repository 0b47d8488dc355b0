"""ScanNet loader (the folders that ScanNet's SensReader exports), also smapkit's training export.

Layout under ``path`` (one scene, e.g. ``scene0000_00``)::

    color/<N>.jpg (or .png)             colour frames, N = 0, 1, 2, ...
    depth/<N>.png                       uint16 millimetres, 0 = invalid (optional)
    pose/<N>.txt                        4x4 camera-to-world (optional); rows of -inf / nan = no pose
    intrinsic/intrinsic_color.txt       4x4 (or 3x3) K of the colour images (required)
    intrinsic/intrinsic_depth.txt       4x4 (or 3x3) K of the depth images
    <scene>_vh_clean_2.ply              optional ground-truth mesh (groundtruth_points)

ScanNet's depth (640x480) and colour (1296x968) differ in size and slightly in field of view.
``resolution=depth`` (default) resizes the colour image to the depth size and gives the depth
camera's K (``intrinsic_depth.txt``; without it the colour K scaled to the depth size);
``resolution=color`` resizes depth (nearest neighbour) to the colour size and gives the colour
K. Either way colour and depth are treated as registered, which ScanNet's export only
approximates.

A frame whose pose has inf / NaN (tracking lost) or whose pose file is missing is skipped and
counted. Rotations slightly off orthonormal are re-orthonormalised, reported once
(:class:`smapkit.datasets.poses.RotationCheck`); a pose far from rigid is a DataError. ScanNet
has no timestamps: frame N gets ``N / fps`` seconds (``fps`` 30).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from smapkit.datasets.base import (DatasetConfig, FrameRecord, RecordDataset, SkipCounter, as_config,
                                   dataset_root, drop_missing_depth, existing_images, require_file,
                                   select_frames)
from smapkit.datasets.depth import first_depth_check, read_depth
from smapkit.datasets.images import image_size, read_image
from smapkit.datasets.points import ground_truth_points
from smapkit.datasets.poses import RotationCheck
from smapkit.datasets.tables import read_matrix
from smapkit.core.errors import DataError
from smapkit.core.interfaces import PluginSpec
from smapkit.core.types import PinholeCamera, SensorRig

LAYOUT = ("<path>/color/<N>.jpg, depth/<N>.png (mm), pose/<N>.txt (4x4 camera-to-world), "
          "intrinsic/intrinsic_color.txt and intrinsic_depth.txt")


@dataclass
class ScannetConfig(DatasetConfig):
    """ScanNet scene export (color/, depth/, pose/, intrinsic/)."""

    resolution: str = "depth"             # depth: colour resized to the depth size; color: depth resized to the colour size
    fps: float = 30.0                     # frame rate for timestamps (ScanNet has none)
    points_file: Optional[str] = None     # ground-truth mesh/points PLY (default: <scene>_vh_clean_2.ply if present)
    depth_max_m: Optional[float] = None   # ground-truth depth beyond this is set to 0
    check_depth_units: bool = True        # refuse depth maps whose median is implausible in millimetres


def read_intrinsics(path: Path) -> np.ndarray:
    """3x3 K from a 4x4 or 3x3 matrix file."""
    text = require_file(path, "intrinsics file").read_text(errors="replace").split()
    shape = (4, 4) if len(text) == 16 else (3, 3)
    K = read_matrix(path, shape, "intrinsics matrix")[:3, :3]
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1:
        raise DataError(path, "not an intrinsic matrix (need fx, fy > 0 and K[2,2] = 1)")
    return K


def read_pose_file(path: Path, check: Optional[RotationCheck] = None) -> Optional[np.ndarray]:
    """4x4 rigid pose of a pose file; None when it holds inf / NaN (ScanNet's "no pose").

    Its rotation goes through ``check`` (:class:`RotationCheck`: re-orthonormalised within the
    tolerance, DataError beyond); without one, a check of its own reports this file.
    """
    pose = read_matrix(path, (4, 4), "4x4 pose")
    if not np.isfinite(pose).all():
        return None
    own = check is None
    check = RotationCheck(str(path)) if own else check
    pose = check.pose(pose, path)
    if own:
        check.report()
    return pose


def numbered_files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    """Files ``<N><suffix>`` in ``folder`` sorted by N (a folder holding other names is fine)."""
    found = [p for p in folder.iterdir() if p.suffix.lower() in suffixes and p.stem.isdigit()]
    return sorted(found, key=lambda p: int(p.stem))


class ScannetDataset(RecordDataset):
    """A ScanNet scene: colour, metric depth and camera-to-world poses."""

    name = "scannet"

    def __init__(self, config: ScannetConfig) -> None:
        self.config = cfg = as_config(config, ScannetConfig)
        self.root = root = dataset_root(cfg, LAYOUT)
        if cfg.resolution not in ("depth", "color"):
            raise DataError(root, f"resolution must be 'depth' or 'color', not '{cfg.resolution}'")
        if cfg.fps <= 0:
            raise DataError(root, "fps must be positive")
        skips = SkipCounter(f"scannet {root}")
        if not (root / "color").is_dir():
            raise DataError(root / "color", f"colour folder not found; expected layout: {LAYOUT}")
        K_color = read_intrinsics(root / "intrinsic" / "intrinsic_color.txt")
        colors = numbered_files(root / "color", (".jpg", ".jpeg", ".png"))
        if not colors:
            raise DataError(root / "color", "no <N>.jpg / <N>.png colour frames")
        has_depth = (root / "depth").is_dir()
        has_pose = (root / "pose").is_dir()
        records = [FrameRecord(int(round(int(p.stem) * 1e9 / cfg.fps)), p,
                               root / "depth" / f"{p.stem}.png" if has_depth else None)
                   for p in colors]
        records = existing_images(select_frames(records, cfg), skips)
        if has_pose:
            check = RotationCheck(f"scannet {root}")
            records = self._attach_poses(records, root, skips, check)
            check.report()
        drop_missing_depth(records, skips)
        if not records:
            raise DataError(root, "no frames to read (missing images or poses, or an empty "
                                  "start/stride/max_frames selection)")
        if cfg.check_depth_units:
            first_depth_check([r.depth_path for r in records], 1e-3, "millimetres")

        color_hw = image_size([r.image_path for r in records])
        depth_paths = [r.depth_path for r in records if r.depth_path is not None]
        self.depth_hw = image_size(depth_paths) if depth_paths else color_hw
        color_cam = PinholeCamera.from_K(K_color, color_hw[1], color_hw[0])
        if cfg.resolution == "color" or self.depth_hw == color_hw:
            camera = color_cam
        else:
            depth_K = root / "intrinsic" / "intrinsic_depth.txt"
            camera = (PinholeCamera.from_K(read_intrinsics(depth_K), self.depth_hw[1], self.depth_hw[0])
                      if depth_K.is_file() else color_cam.scaled(self.depth_hw[1], self.depth_hw[0]))
        self._init_stream(SensorRig(camera=camera), records, skips, depth_scale=1e-3,
                          depth_max_m=cfg.depth_max_m)

    @staticmethod
    def _attach_poses(records: list[FrameRecord], root: Path, skips: SkipCounter,
                      check: RotationCheck) -> list[FrameRecord]:
        kept = []
        for r in records:
            path = root / "pose" / f"{r.image_path.stem}.txt"
            if not path.is_file():
                skips.add("pose file missing (frame skipped)", path)
                continue
            pose = read_pose_file(path, check)
            if pose is None:
                skips.add("invalid pose, inf/nan (frame skipped)", path)
                continue
            r.gt_world_T_cam = pose
            kept.append(r)
        return kept

    def _load_image(self, record: FrameRecord) -> Optional[np.ndarray]:
        image = read_image(record.image_path)
        cam = self._rig.camera
        if image is not None and image.shape[:2] != (cam.height, cam.width):
            image = cv2.resize(image, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        return image

    def _load_depth(self, record: FrameRecord) -> Optional[np.ndarray]:
        if record.depth_path is None:
            return None
        depth = read_depth(record.depth_path, 1e-3)
        cam = self._rig.camera
        if depth is None:
            self._unreadable_depth(record.depth_path)
        elif depth.shape != (cam.height, cam.width):
            depth = cv2.resize(depth, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
        return depth

    def groundtruth_points(self) -> Optional[np.ndarray]:
        """Vertices of ``points_file`` or ``<scene>_vh_clean_2.ply`` (the protocol's ground truth)."""
        if getattr(self, "_points", None) is not None:
            return self._points
        if self.config.points_file:
            path = Path(self.config.points_file).expanduser()
            path = require_file(path if path.is_absolute() else self.root / path, "points_file")
        else:
            found = sorted(self.root.glob("*_vh_clean_2.ply"))
            if not found:
                return None
            path = found[0]
        self._points = ground_truth_points(path, sample_mesh=False)
        return self._points


SPEC = PluginSpec(name="scannet", config=ScannetConfig,
                  description="ScanNet scene export (color/, depth/, pose/, intrinsic/)",
                  target=ScannetDataset)
