"""A plain folder of posed RGB(-D) frames: the "run on your own recordings" path.

Layout under ``path`` (that of ``../shared/data/hololens_office``)::

    images/<name>.png (or .jpg)   undistorted 8-bit RGB or gray frames, in sorted-name order
    depth/<name>.png              optional: uint16 millimetres, 0 = invalid, same name (and size,
                                  unless K_depth.txt)
    poses.txt                     optional: one flattened 4x4 camera-to-world pose per line,
                                  in the images' sorted-name order
    K.txt                         3x3 intrinsics of the images (required)
    K_depth.txt                   optional: 3x3 intrinsics of the depth maps when they come from
                                  another camera at the same pose (a Kinect's IR camera); the
                                  depth maps may then have another size
    timestamps.txt                optional: one timestamp per line (ns integers, or seconds with
                                  a decimal point); otherwise frame i is at i / fps

Laying out your own data:
- Images must be undistorted; K.txt is their 3x3 pinhole matrix (pixel centres at integers).
- Poses must be **camera-to-world** (``world_T_cam``: its last column is the camera centre in
  the world). COLMAP's ``images.txt`` stores world-to-camera (``qw qx qy qz tx ty tz`` with
  ``t = -R c``): invert it. ARKit's ``ARCamera.transform`` is camera-to-world but in a camera
  frame with y up and z backwards: right-multiply it by ``diag(1, -1, -1, 1)`` to get
  smapkit's (OpenCV) camera, x right, y down, z forward.
- Metric depth is optional; without it no depth metrics can be computed. Depth from a
  separate depth camera that shares the images' poses (``K_depth.txt``) is resampled into the
  colour camera (pure intrinsics remap, nearest neighbour), so frames' ``gt_depth`` lies on the
  image grid; ``dataset.depth_camera`` is the depth camera. Depth registered to the colour
  images by the sensor needs no ``K_depth.txt``.
- Rotations off orthonormal by up to 1e-2 (max |RᵀR - I|) are re-orthonormalised and
  reported once; a pose beyond that is a DataError naming its line.

The loader checks the pose convention when it can. With depth, it back-projects a frame's depth
into a neighbour under the given poses and under their inverses; if only the inverses make the
depths agree, it raises a DataError (``pose_convention=world_to_camera`` reads such files,
``check_poses=false`` skips the check). Without depth, it warns when the camera centres travel
far more than the inverses' centres would (the signature of inverted poses on a rotating camera).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from smapkit.datasets.base import (DatasetConfig, FrameRecord, RecordDataset, SkipCounter, as_config,
                                   dataset_root, drop_missing_depth, log, select_frames)
from smapkit.datasets.depth import first_depth_check, read_depth
from smapkit.datasets.images import image_size
from smapkit.datasets.points import ground_truth_points
from smapkit.datasets.poses import RotationCheck
from smapkit.datasets.tables import read_matrix, read_table
from smapkit.core.errors import DataError
from smapkit.core.interfaces import PluginSpec
from smapkit.core.types import PinholeCamera, SensorRig

LAYOUT = ("<path>/images/*.png, K.txt (3x3); optional depth/*.png (uint16 mm, same names; "
          "K_depth.txt when taken with another camera), "
          "poses.txt (one flattened 4x4 camera-to-world per line, sorted-name order), timestamps.txt")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class FolderConfig(DatasetConfig):
    """A folder of images (+ depth) with poses.txt and K.txt (e.g. your own recording)."""

    fps: float = 30.0                       # frame rate for timestamps when there is no timestamps.txt
    pose_convention: str = "camera_to_world"  # or world_to_camera (poses.txt is inverted on reading)
    check_poses: bool = True                # refuse poses that look inverted (see the module docs)
    points_file: Optional[str] = None       # ground-truth points/mesh PLY, relative to path
    depth_max_m: Optional[float] = None     # ground-truth depth beyond this is set to 0
    check_depth_units: bool = True          # refuse depth maps whose median is implausible in millimetres


def read_poses_txt(path: Path, skips: SkipCounter) -> np.ndarray:
    """``poses.txt``: (N, 4, 4) rigid poses from one flattened 4x4 per line (rotations
    re-orthonormalised, :class:`RotationCheck`); DataError names a bad line."""
    table = read_table(path, 16, skips)
    values = table.floats(range(16)).reshape(-1, 4, 4)
    check = RotationCheck(str(path))
    poses = check.poses(values, path, table.lines, hint="; write the 16 numbers row by row")
    check.report()
    return poses


def read_intrinsics(path: Path, what: str) -> np.ndarray:
    """A 3x3 pinhole matrix file (fx, fy > 0, last row 0 0 1)."""
    K = read_matrix(path, (3, 3), what)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise DataError(path, "not a 3x3 intrinsic matrix (fx, fy > 0, last row 0 0 1)")
    return K


def depth_agreement(depth_a: np.ndarray, depth_b: np.ndarray, camera: PinholeCamera,
                    world_T_a: np.ndarray, world_T_b: np.ndarray, tolerance_m: float = 0.05,
                    step: int = 4) -> float:
    """Share of frame a's depth pixels (every ``step``-th) that, moved into frame b, land on a
    valid depth of b within ``tolerance_m``. 0 when nothing lands in b."""
    v, u = np.mgrid[0:depth_a.shape[0]:step, 0:depth_a.shape[1]:step]
    z = depth_a[v, u].astype(np.float64)
    valid = z > 0
    u, v, z = u[valid], v[valid], z[valid]
    points_a = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], axis=1)
    b_T_a = np.linalg.inv(world_T_b) @ world_T_a
    points_b = points_a @ b_T_a[:3, :3].T + b_T_a[:3, 3]
    zb = points_b[:, 2]
    front = zb > 1e-3
    ub = np.round(points_b[front, 0] / zb[front] * camera.fx + camera.cx).astype(np.int64)
    vb = np.round(points_b[front, 1] / zb[front] * camera.fy + camera.cy).astype(np.int64)
    zb = zb[front]
    inside = (ub >= 0) & (ub < depth_b.shape[1]) & (vb >= 0) & (vb < depth_b.shape[0])
    measured = depth_b[vb[inside], ub[inside]]
    have = measured > 0
    if have.sum() == 0:
        return 0.0
    return float((np.abs(measured[have] - zb[inside][have]) <= tolerance_m).mean())


def read_timestamps(path: Path, count: int, skips: SkipCounter) -> np.ndarray:
    """``timestamps.txt``: ``count`` rows of ns integers or seconds with a decimal point."""
    table = read_table(path, 1, skips)
    if len(table) != count:
        raise DataError(path, f"has {len(table)} timestamps for {count} images")
    unit = "s" if any("." in row[0] or "e" in row[0].lower() for row in table.rows) else "ns"
    times = table.times_ns(0, unit)
    steps = np.diff(times)
    if (steps <= 0).any():
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise DataError(path, "timestamps must increase", line=table.lines[i])
    return times


class FolderDataset(RecordDataset):
    """Posed frames from a plain folder (``images/``, ``depth/``, ``poses.txt``, ``K.txt``)."""

    name = "folder"

    def __init__(self, config: FolderConfig) -> None:
        self.config = cfg = as_config(config, FolderConfig)
        self.root = root = dataset_root(cfg, LAYOUT)
        if cfg.pose_convention not in ("camera_to_world", "world_to_camera"):
            raise DataError(root, f"pose_convention must be camera_to_world or world_to_camera, "
                                  f"not '{cfg.pose_convention}'")
        if cfg.fps <= 0:
            raise DataError(root, "fps must be positive")
        skips = SkipCounter(f"folder {root}")
        if not (root / "images").is_dir():
            raise DataError(root / "images", f"image folder not found; expected layout: {LAYOUT}")
        images = sorted(p for p in (root / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not images:
            raise DataError(root / "images", f"no .png/.jpg images; expected layout: {LAYOUT}")
        K = read_intrinsics(root / "K.txt", f"3x3 intrinsics K; expected layout: {LAYOUT}")

        stamps_path = root / "timestamps.txt"
        times = (read_timestamps(stamps_path, len(images), skips) if stamps_path.is_file()
                 else np.round(np.arange(len(images)) * 1e9 / cfg.fps).astype(np.int64))
        depth_dir = root / "depth"
        records = [FrameRecord(int(t), p, depth_dir / f"{p.stem}.png" if depth_dir.is_dir() else None)
                   for t, p in zip(times, images)]
        poses_path = root / "poses.txt"
        if poses_path.is_file():
            poses = read_poses_txt(poses_path, skips)
            if len(poses) != len(images):
                raise DataError(poses_path, f"has {len(poses)} poses for {len(images)} images in "
                                            f"images/ (one line per image, sorted-name order)")
            if cfg.pose_convention == "world_to_camera":
                poses = np.linalg.inv(poses)
            for r, pose in zip(records, poses):
                r.gt_world_T_cam = pose
        records = select_frames(records, cfg)
        drop_missing_depth(records, skips)
        if not records:
            raise DataError(root, "the start/stride/max_frames selection is empty")
        if cfg.check_depth_units:
            first_depth_check([r.depth_path for r in records], 1e-3, "millimetres")
        height, width = image_size([r.image_path for r in records])
        camera = depth_camera = PinholeCamera.from_K(K, width, height)
        depth_paths = [r.depth_path for r in records if r.depth_path is not None]
        if (root / "K_depth.txt").is_file() and depth_paths:
            depth_h, depth_w = image_size(depth_paths)
            depth_camera = PinholeCamera.from_K(read_intrinsics(root / "K_depth.txt", "3x3 depth intrinsics"),
                                                depth_w, depth_h)
        if cfg.check_poses and poses_path.is_file():
            check_pose_convention(records, depth_camera, poses_path)
        self._init_stream(SensorRig(camera=camera), records, skips, depth_scale=1e-3,
                          depth_max_m=cfg.depth_max_m, depth_camera=depth_camera)

    def groundtruth_points(self) -> Optional[np.ndarray]:
        if not self.config.points_file:
            return None
        if getattr(self, "_points", None) is None:
            path = Path(self.config.points_file).expanduser()
            self._points = ground_truth_points(path if path.is_absolute() else self.root / path)
        return self._points


def check_pose_convention(records: list[FrameRecord], camera: PinholeCamera, poses_path: Path) -> None:
    """DataError (depth) or warning (no depth) when the poses look inverted; see the module docs.
    ``camera``: that of the depth maps (the depth camera)."""
    posed = [r for r in records if r.gt_world_T_cam is not None]
    if len(posed) < 2:
        return
    with_depth = [r for r in posed if r.depth_path is not None]
    if len(with_depth) >= 2:
        given, inverted = [], []
        n = len(with_depth)
        for i in sorted({0, n // 4, n // 2, 3 * n // 4}):   # pairs two frames apart
            a, b = with_depth[i], with_depth[min(i + 2, n - 1)]
            if a is b:
                continue
            da, db = read_depth(a.depth_path, 1e-3), read_depth(b.depth_path, 1e-3)
            if da is None or db is None or da.shape != (camera.height, camera.width) or da.shape != db.shape:
                continue
            Ta, Tb = a.gt_world_T_cam, b.gt_world_T_cam
            given.append(depth_agreement(da, db, camera, Ta, Tb))
            inverted.append(depth_agreement(da, db, camera, np.linalg.inv(Ta), np.linalg.inv(Tb)))
        if given and np.mean(inverted) > 0.5 and np.mean(given) < 0.5 * np.mean(inverted):
            raise DataError(poses_path, f"the poses look world-to-camera: neighbouring depth maps agree "
                                        f"for {np.mean(inverted):.0%} of pixels with the inverted poses but "
                                        f"{np.mean(given):.0%} with the given ones; poses must be "
                                        f"camera-to-world (set pose_convention=world_to_camera to invert "
                                        f"them, or check_poses=false)")
        return
    poses = np.stack([r.gt_world_T_cam for r in posed])
    centres = poses[:, :3, 3]
    inv_centres = np.linalg.inv(poses)[:, :3, 3]
    length = np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()
    inv_length = np.linalg.norm(np.diff(inv_centres, axis=0), axis=1).sum()
    if length > 0.1 and length > 3.0 * inv_length:
        log.warning("%s: the camera centres travel %.2f m, but only %.2f m if the poses were "
                    "inverted; are they world-to-camera? (set pose_convention=world_to_camera)",
                    poses_path, length, inv_length)


SPEC = PluginSpec(name="folder", config=FolderConfig,
                  description="plain folder: images/, depth/ (mm), poses.txt (camera-to-world), K.txt",
                  target=FolderDataset)
