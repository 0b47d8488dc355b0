"""A COLMAP sparse model as poses and intrinsics for a folder of images (``dataset=colmap``).

Layout under ``path`` (what ``colmap automatic_reconstructor`` or ``colmap mapper`` leave)::

    images/<name>                     the images the model was reconstructed from
    sparse/0/cameras.{txt,bin}        intrinsics (any of sparse/0, sparse, or ``model=...``)
    sparse/0/images.{txt,bin}         one pose per registered image (world-to-camera)
    sparse/0/points3D.{txt,bin}       optional: the sparse points (used for the depth range)
    depth/<stem>.png                  optional: uint16 millimetre depth with the image's stem

Both the text and the binary format are read (no pycolmap needed). COLMAP stores
world-to-camera rotations as ``qw qx qy qz`` and ``t = -R c``; frames carry the inverse,
camera-to-world, as ``gt_world_T_cam``, so ``tracker=groundtruth`` maps with the SfM poses.
Frames are the registered images in name order, at ``i / fps`` seconds. Images of other
cameras than ``camera_id`` (default: the camera most images use) are skipped and counted.
Distorted camera models (SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV, OPENCV_FISHEYE) are
undistorted to the same K.

Scale: an SfM model has an arbitrary scale, while stereo and fusion settings are in metres.
``scale`` multiplies the model's translations (set it from a known distance); the loader logs
the depth range of the sparse points so ``mvs.min_depth`` / ``mvs.max_depth`` and the fuser's
voxel size can be set to match.
"""
from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from smapkit.datasets.base import (DatasetConfig, FrameRecord, RecordDataset, SkipCounter, as_config,
                                   dataset_root, drop_missing_depth, existing_images, log, select_frames)
from smapkit.datasets.depth import first_depth_check
from smapkit.datasets.images import Undistorter
from smapkit.datasets.poses import RotationCheck
from smapkit.core.errors import DataError
from smapkit.core.geometry import quat_to_rotation
from smapkit.core.interfaces import PluginSpec
from smapkit.core.types import PinholeCamera, SensorRig

LAYOUT = ("<path>/images/<name> and a COLMAP sparse model <path>/sparse/0/{cameras,images}.{txt,bin} "
          "(points3D optional); optional depth/<stem>.png (uint16 mm)")

#: model name -> (model id, number of parameters)
CAMERA_MODELS = {"SIMPLE_PINHOLE": (0, 3), "PINHOLE": (1, 4), "SIMPLE_RADIAL": (2, 4), "RADIAL": (3, 5),
                 "OPENCV": (4, 8), "OPENCV_FISHEYE": (5, 8), "FULL_OPENCV": (6, 12), "FOV": (7, 5),
                 "SIMPLE_RADIAL_FISHEYE": (8, 4), "RADIAL_FISHEYE": (9, 5), "THIN_PRISM_FISHEYE": (10, 12)}
MODEL_NAMES = {i: name for name, (i, _) in CAMERA_MODELS.items()}


@dataclass
class ColmapCamera:
    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass
class ColmapImage:
    image_id: int
    q_wxyz: np.ndarray            # world-to-camera rotation
    t: np.ndarray                 # world-to-camera translation
    camera_id: int
    name: str
    point3d_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # -1: none

    @property
    def world_T_cam(self) -> np.ndarray:
        """Camera-to-world 4x4 (the inverse of COLMAP's world-to-camera pose)."""
        q = np.asarray(self.q_wxyz, np.float64)
        R = quat_to_rotation(np.array([q[1], q[2], q[3], q[0]]) / np.linalg.norm(q))
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ np.asarray(self.t, np.float64)
        return T


@dataclass
class ColmapConfig(DatasetConfig):
    """A COLMAP sparse model (text or binary) over a folder of images."""

    images: str = "images"            # image folder, relative to path
    model: Optional[str] = None       # sparse model folder relative to path (default: sparse/0, sparse, path)
    camera_id: Optional[int] = None   # the camera to use (default: the one most images have)
    fps: float = 30.0                 # frame i is at i / fps seconds
    scale: float = 1.0                # multiplies the model's translations (SfM scale -> metres)
    undistort: bool = True            # undistort images of distorted camera models
    depth: Optional[str] = None       # optional depth folder (uint16 mm, same stem as the image)
    check_depth_units: bool = True    # refuse depth maps whose median is implausible in millimetres


# ----------------------------------------------------------------------------- text format

def _data_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of a COLMAP text file, header comments dropped, empty lines kept
    (an image without observations has an empty second line)."""
    lines = path.read_text(errors="replace").splitlines()
    return [(i, line.strip()) for i, line in enumerate(lines, start=1) if not line.startswith("#")]


def _numbers(tokens: list[str], path: Path, line: int, kind=float) -> list:
    try:
        return [kind(t) for t in tokens]
    except ValueError:
        raise DataError(path, f"expected numbers, got {' '.join(tokens)!r}", line=line) from None


def read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    cameras = {}
    for line, text in _data_lines(path):
        if not text:
            continue
        tokens = text.split()
        if len(tokens) < 4 or tokens[1] not in CAMERA_MODELS:
            raise DataError(path, f"expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...' with a COLMAP model "
                                  f"({', '.join(CAMERA_MODELS)}), got {text!r}", line=line)
        model = tokens[1]
        params = _numbers(tokens[4:], path, line)
        if len(params) != CAMERA_MODELS[model][1]:
            raise DataError(path, f"{model} has {CAMERA_MODELS[model][1]} parameters, got {len(params)}", line=line)
        cid, width, height = _numbers(tokens[:1] + tokens[2:4], path, line, int)
        cameras[cid] = ColmapCamera(cid, model, width, height, tuple(params))
    return cameras


def read_images_text(path: Path) -> dict[int, ColmapImage]:
    lines = _data_lines(path)
    while lines and not lines[-1][1]:
        lines.pop()
    images, image_lines = {}, []
    i = 0
    while i < len(lines):
        line, text = lines[i]
        if not text:
            i += 1
            continue
        tokens = text.split()
        if len(tokens) < 10:
            raise DataError(path, f"expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {text!r}",
                            line=line)
        values = _numbers(tokens[1:8], path, line)
        image_id, camera_id = _numbers([tokens[0], tokens[8]], path, line, int)
        points = lines[i + 1][1].split() if i + 1 < len(lines) else []
        if len(points) % 3:
            raise DataError(path, "the POINTS2D line must hold triples 'X Y POINT3D_ID'", line=lines[i + 1][0])
        ids = np.array(_numbers(points[2::3], path, lines[i + 1][0], int), np.int64) if points else np.zeros(0, np.int64)
        images[image_id] = ColmapImage(image_id, np.array(values[:4]), np.array(values[4:7]), camera_id,
                                       " ".join(tokens[9:]), ids)
        image_lines.append(line)
        i += 2
    return _unit_quaternions(images, path, image_lines)


def _unit_quaternions(images: dict[int, ColmapImage], path: Path,
                      lines: Optional[list[int]] = None) -> dict[int, ColmapImage]:
    """``images`` with their quaternions normalised; DataError for one far from unit norm
    (:class:`RotationCheck`)."""
    if images:
        check = RotationCheck(str(path))
        unit = check.quaternions(np.stack([im.q_wxyz for im in images.values()]), path, lines)
        for im, q in zip(images.values(), unit):
            im.q_wxyz = q
        check.report()
    return images


def read_points_text(path: Path) -> dict[int, np.ndarray]:
    points = {}
    for line, text in _data_lines(path):
        if not text:
            continue
        tokens = text.split()
        if len(tokens) < 8:
            raise DataError(path, f"expected 'POINT3D_ID X Y Z R G B ERROR TRACK...', got {text!r}", line=line)
        points[int(_numbers(tokens[:1], path, line, int)[0])] = np.array(_numbers(tokens[1:4], path, line))
    return points


# ----------------------------------------------------------------------------- binary format

class _Reader:
    def __init__(self, path: Path) -> None:
        self.path, self.data, self.pos = path, path.read_bytes(), 0

    def read(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise DataError(self.path, f"truncated binary model (ends at byte {len(self.data)})")
        values = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return values

    def string(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise DataError(self.path, "truncated binary model (an image name has no end)")
        text = self.data[self.pos:end].decode(errors="replace")
        self.pos = end + 1
        return text


def read_cameras_binary(path: Path) -> dict[int, ColmapCamera]:
    r = _Reader(path)
    cameras = {}
    for _ in range(r.read("Q")[0]):
        cid, model_id, width, height = r.read("iiQQ")
        if model_id not in MODEL_NAMES:
            raise DataError(path, f"unknown camera model id {model_id}")
        model = MODEL_NAMES[model_id]
        cameras[cid] = ColmapCamera(cid, model, width, height, r.read("d" * CAMERA_MODELS[model][1]))
    return cameras


def read_images_binary(path: Path) -> dict[int, ColmapImage]:
    r = _Reader(path)
    images = {}
    for _ in range(r.read("Q")[0]):
        image_id, *values, camera_id = r.read("i7di")
        name = r.string()
        n = r.read("Q")[0]
        if r.pos + 24 * n > len(r.data):
            raise DataError(path, f"truncated binary model (image {image_id}'s points)")
        rows = np.frombuffer(r.data, dtype=[("x", "<f8"), ("y", "<f8"), ("id", "<i8")], count=n, offset=r.pos)
        r.pos += 24 * n
        ids = rows["id"].astype(np.int64)
        images[image_id] = ColmapImage(image_id, np.array(values[:4]), np.array(values[4:7]), camera_id, name, ids)
    return _unit_quaternions(images, path)


def read_points_binary(path: Path) -> dict[int, np.ndarray]:
    r = _Reader(path)
    points = {}
    for _ in range(r.read("Q")[0]):
        pid, x, y, z, _r, _g, _b, _err, track = r.read("Q3d3BdQ")
        r.read("ii" * track)
        points[pid] = np.array([x, y, z])
    return points


def read_model(folder: Path) -> tuple[dict[int, ColmapCamera], dict[int, ColmapImage], dict[int, np.ndarray]]:
    """(cameras, images, points) of a sparse model folder, text or binary (text preferred)."""
    out = []
    for stem, text_reader, binary_reader in (("cameras", read_cameras_text, read_cameras_binary),
                                             ("images", read_images_text, read_images_binary),
                                             ("points3D", read_points_text, read_points_binary)):
        if (folder / f"{stem}.txt").is_file():
            out.append(text_reader(folder / f"{stem}.txt"))
        elif (folder / f"{stem}.bin").is_file():
            out.append(binary_reader(folder / f"{stem}.bin"))
        elif stem == "points3D":
            out.append({})
        else:
            raise DataError(folder / f"{stem}.txt", f"missing (nor {stem}.bin); expected layout: {LAYOUT}")
    return out[0], out[1], out[2]


def find_model(root: Path, model: Optional[str]) -> Path:
    if model:
        folder = Path(model).expanduser()
        folder = folder if folder.is_absolute() else root / folder
        if not folder.is_dir():
            raise DataError(folder, f"sparse model folder not found; expected layout: {LAYOUT}")
        return folder
    for folder in (root / "sparse" / "0", root / "sparse", root):
        if any((folder / f"cameras.{ext}").is_file() for ext in ("txt", "bin")):
            return folder
    raise DataError(root / "sparse" / "0", f"no COLMAP model (cameras.txt/.bin) in sparse/0, sparse or the "
                                           f"folder itself; expected layout: {LAYOUT}")


def pinhole_of(camera: ColmapCamera, path: Path) -> tuple[PinholeCamera, str]:
    """(raw PinholeCamera with OpenCV distortion, "radial-tangential" | "equidistant")."""
    p, m = camera.params, camera.model
    w, h = camera.width, camera.height
    if m == "SIMPLE_PINHOLE":
        return PinholeCamera(w, h, p[0], p[0], p[1], p[2]), "radial-tangential"
    if m == "PINHOLE":
        return PinholeCamera(w, h, p[0], p[1], p[2], p[3]), "radial-tangential"
    if m == "SIMPLE_RADIAL":
        return PinholeCamera(w, h, p[0], p[0], p[1], p[2], (p[3], 0.0, 0.0, 0.0)), "radial-tangential"
    if m == "RADIAL":
        return PinholeCamera(w, h, p[0], p[0], p[1], p[2], (p[3], p[4], 0.0, 0.0)), "radial-tangential"
    if m == "OPENCV":
        return PinholeCamera(w, h, p[0], p[1], p[2], p[3], tuple(p[4:8])), "radial-tangential"
    if m == "FULL_OPENCV":
        return PinholeCamera(w, h, p[0], p[1], p[2], p[3], tuple(p[4:12])), "radial-tangential"
    if m == "OPENCV_FISHEYE":
        return PinholeCamera(w, h, p[0], p[1], p[2], p[3], tuple(p[4:8])), "equidistant"
    raise DataError(path, f"camera {camera.camera_id}: COLMAP model {m} is not supported (use PINHOLE, "
                          f"SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV or OPENCV_FISHEYE, or undistort with "
                          f"`colmap image_undistorter`)")


def sparse_depth_range(images: list[ColmapImage], points: dict[int, np.ndarray],
                       scale: float) -> Optional[tuple[float, float]]:
    """5th and 95th percentile depth of the observed sparse points in their cameras (scaled)."""
    depths = []
    for image in images:
        ids = image.point3d_ids[image.point3d_ids >= 0]
        xyz = np.array([points[i] for i in ids if i in points])
        if len(xyz):
            cam_T_world = np.linalg.inv(image.world_T_cam)
            depths.append((xyz @ cam_T_world[:3, :3].T + cam_T_world[:3, 3])[:, 2])
    if not depths:
        return None
    d = np.concatenate(depths) * scale
    d = d[d > 0]
    return (float(np.percentile(d, 5)), float(np.percentile(d, 95))) if len(d) else None


class ColmapDataset(RecordDataset):
    """Registered images of a COLMAP model with their (inverted) poses."""

    name = "colmap"

    def __init__(self, config: ColmapConfig) -> None:
        self.config = cfg = as_config(config, ColmapConfig)
        self.root = root = dataset_root(cfg, LAYOUT)
        if cfg.fps <= 0 or cfg.scale <= 0:
            raise DataError(root, "fps and scale must be positive")
        skips = SkipCounter(f"colmap {root}")
        self.model_dir = model_dir = find_model(root, cfg.model)
        cameras, images, points = read_model(model_dir)
        if not images:
            raise DataError(model_dir, "the model has no registered images")
        counts = Counter(im.camera_id for im in images.values())
        camera_id = cfg.camera_id if cfg.camera_id is not None else counts.most_common(1)[0][0]
        if camera_id not in cameras:
            raise DataError(model_dir, f"camera {camera_id} is not in the model (cameras: "
                                       f"{', '.join(map(str, sorted(cameras)))})")
        chosen = sorted((im for im in images.values() if im.camera_id == camera_id), key=lambda im: im.name)
        skips.add(f"image of another camera than {camera_id} (set camera_id)", model_dir,
                  len(images) - len(chosen))
        raw_camera, model = pinhole_of(cameras[camera_id], model_dir)

        image_dir = root / cfg.images
        if not image_dir.is_dir():
            raise DataError(image_dir, f"image folder not found; expected layout: {LAYOUT}")
        depth_dir = (root / cfg.depth) if cfg.depth else None
        times = np.round(np.arange(len(chosen)) * 1e9 / cfg.fps).astype(np.int64)
        records = []
        for t, im in zip(times, chosen):
            pose = im.world_T_cam
            pose[:3, 3] *= cfg.scale
            records.append(FrameRecord(int(t), image_dir / im.name,
                                       depth_dir / f"{Path(im.name).stem}.png" if depth_dir else None, pose))
        self.depth_range_m = sparse_depth_range(chosen, points, cfg.scale)
        if self.depth_range_m is not None:
            log.info("colmap %s: sparse points lie %.3g-%.3g (5-95%%) in front of the cameras, in model "
                     "units x scale=%g; stereo and fusion assume metres", root, *self.depth_range_m, cfg.scale)
        records = existing_images(select_frames(records, cfg), skips)
        if not records:
            raise DataError(image_dir, f"none of the model's images ({chosen[0].name}, ...) are in this folder")
        drop_missing_depth(records, skips)
        if cfg.check_depth_units:
            first_depth_check([r.depth_path for r in records], 1e-3, "millimetres")
        undistorter, camera = None, raw_camera.undistorted()
        if any(raw_camera.distortion):
            if not cfg.undistort:
                raise DataError(model_dir, f"camera {camera_id} ({cameras[camera_id].model}) is distorted; "
                                           f"frames must be undistorted (undistort=true)")
            undistorter = Undistorter(raw_camera, model)
        self._init_stream(SensorRig(camera=camera), records, skips, undistorter=undistorter, depth_scale=1e-3)


SPEC = PluginSpec(name="colmap", config=ColmapConfig,
                  description="COLMAP sparse model (text or binary) as poses and intrinsics of an image folder",
                  target=ColmapDataset)
