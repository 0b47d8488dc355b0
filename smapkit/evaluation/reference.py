"""Reference surfaces for mesh scores on real recordings, and mesh-to-mesh agreement.

Real RGB-D datasets (7-Scenes, TUM, ETH3D, a folder with ``depth/``) have sensor depth and
poses but no ground-truth mesh. As the 7-Scenes / ScanNet mesh protocols of TransformerFusion
and SimpleRecon do, the reference is a TSDF fusion of the sequence's own depth maps at
their ground-truth poses: 1 cm voxels, 4 cm truncation (TANDEM's CUDA TSDF), depth up to
5 m (the culling range of the mesh protocol), every frame or evenly spaced frames up to
``max_frames``. Its mesh vertices are the ground-truth points.

Depth from a separate depth camera (7-Scenes' Kinect, a folder with ``K_depth.txt``) reaches
the fusion already resampled into the colour camera by the loader (``Frame.gt_depth`` lies on
``Frame.camera``'s grid), so back-projecting it with ``Frame.camera`` is back-projecting the raw
maps with the depth camera.

The fuser is a plugin, built through the registry by name (``ReferenceParams.fuser``, the
run's ``evaluation.reference_fuser``; ``torch_tsdf`` by default) from its own config with the
settings above.

The fusion runs once per sequence and is cached as ``<cache>/reference/<name>-<hash>.npz``
(``$SMAPKIT_CACHE`` or ``~/.cache/smapkit``, beside the synthetic sequences); the hash covers
everything the fusion reads: the fused frames' timestamps, poses, depth maps (their bytes) and
cameras (size and intrinsics), the dataset's depth camera, the frame stride, the frame budget,
and the fuser's name and whole config (voxel size, truncation, depth range and its defaults).
"""
from __future__ import annotations

import hashlib
import io
import json
import logging
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import Dataset, Fuser
from smapkit.core.types import Mesh, PinholeCamera

log = logging.getLogger(__name__)
FORMAT = "smapkit-reference-2"


@dataclass(frozen=True)
class ReferenceParams:
    """How the reference is fused: the fuser plugin and the settings given to its config."""

    fuser: str = "torch_tsdf"
    voxel_size: float = 0.01
    sdf_trunc: float = 0.04
    depth_min: float = 0.1
    depth_max: float = 5.0
    max_frames: int = 300


@dataclass(frozen=True)
class Reference:
    """Reference points and the line ``metrics.json`` states about them."""

    points: np.ndarray
    description: str
    path: Path | None = None


def describe(params: ReferenceParams, frames: int) -> str:
    return (f"mesh fused from the dataset's sensor depth at its ground-truth poses ({frames} frames, "
            f"{params.fuser}, {params.voxel_size * 100:g} cm voxels, {params.sdf_trunc * 100:g} cm truncation, "
            f"depth {params.depth_min:g}-{params.depth_max:g} m)")


def _frames_with_depth(dataset: Dataset, stride: int):
    for frame in dataset:
        if frame.index % stride == 0 and frame.gt_depth is not None and frame.gt_world_T_cam is not None:
            yield frame


def _camera_key(camera: PinholeCamera | None) -> list | None:
    if camera is None:
        return None
    return [int(camera.width), int(camera.height), *(round(float(v), 9) for v in
                                                     (camera.fx, camera.fy, camera.cx, camera.cy)),
            [round(float(d), 12) for d in camera.distortion]]


FUSER_SETTINGS = ("voxel_size", "sdf_trunc", "depth_min", "depth_max")


def fuser_config(params: ReferenceParams, registry=None) -> Any:
    """The config of ``params.fuser`` (a registered fuser plugin) with the reference settings;
    SmapkitError when no such fuser is installed or its config lacks one of the settings."""
    from smapkit.core.registry import default_registry

    registry = registry if registry is not None else default_registry()
    config_class = registry.get("fuser", params.fuser).config
    missing = [k for k in FUSER_SETTINGS if k not in {f.name for f in fields(config_class)}]
    if missing:
        raise SmapkitError(f"evaluation.reference_fuser={params.fuser}: its config has no "
                           f"{', '.join(missing)}; the reference fusion needs a TSDF fuser")
    return config_class(**{k: getattr(params, k) for k in FUSER_SETTINGS})


def _fingerprint(dataset: Dataset, params: ReferenceParams, stride: int, config: Any) -> tuple[str, int]:
    """(cache key, frames fused): a hash of everything :func:`fuse_reference_mesh` reads,
    ``config`` (the fuser's whole config) included."""
    depth_camera = getattr(dataset, "depth_camera", None)     # None: a Dataset-like object without it
    digest = hashlib.sha1(json.dumps({"format": FORMAT, **asdict(params), "stride": stride,
                                      "fuser_config": asdict(config),
                                      "depth_camera": _camera_key(depth_camera)}, default=str).encode())
    count = 0
    for frame in _frames_with_depth(dataset, stride):
        depth = np.ascontiguousarray(frame.gt_depth, np.float32)
        digest.update(np.int64(frame.timestamp_ns).tobytes())
        digest.update(np.round(np.asarray(frame.gt_world_T_cam, np.float64), 6).tobytes())
        digest.update(json.dumps(_camera_key(frame.camera)).encode())
        digest.update(np.array(depth.shape, np.int64).tobytes())
        digest.update(depth.tobytes())
        count += 1
    return digest.hexdigest()[:16], count


def fuse_reference_mesh(dataset: Dataset, params: ReferenceParams = ReferenceParams(), stride: int = 1,
                        registry=None) -> Mesh:
    """The TSDF mesh of ``dataset``'s sensor depth at its ground-truth poses, fused by the
    fuser plugin ``params.fuser`` (found through ``registry``, default: the installed plugins)."""
    from smapkit.core.progress import track
    from smapkit.core.registry import default_registry

    registry = registry if registry is not None else default_registry()
    fuser: Fuser = registry.build("fuser", params.fuser, fuser_config(params, registry))
    frames = math.ceil(len(dataset) / stride)  # at most: frames without depth are left out
    for frame in track(_frames_with_depth(dataset, stride), frames, "reference fusion", "frame"):
        fuser.integrate(frame.gt_depth, frame.image, frame.camera, frame.gt_world_T_cam)
    if getattr(fuser, "skipped", None):
        log.info("reference fusion skipped: %s", fuser.skipped)
    return fuser.extract_mesh()


def sensor_depth_reference(dataset: Dataset, cache_dir: str | Path | None = None,
                           params: ReferenceParams | None = None, *, fuser: str | None = None,
                           registry=None) -> Reference | None:
    """Reference points fused from ``dataset``'s sensor depth (cached), or None when the
    dataset has no frame with both depth and a ground-truth pose.

    ``fuser`` names the fuser plugin (the run's ``evaluation.reference_fuser``) in place of
    ``params.fuser``; ``registry`` finds it (default: the installed plugins).
    """
    from smapkit.io.atomic import atomic_write_bytes
    from smapkit.world.sequence import default_cache_dir

    params = params if params is not None else ReferenceParams()
    if fuser is not None:
        params = replace(params, fuser=fuser)

    stride = max(1, math.ceil(len(dataset) / max(1, params.max_frames)))
    key, frames = _fingerprint(dataset, params, stride, fuser_config(params, registry))
    if frames == 0:
        return None
    description = describe(params, frames)
    name = "".join(c if c.isalnum() or c in "-_" else "_" for c in str(getattr(dataset, "name", "dataset")))
    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / "reference" / f"{name}-{key}.npz"
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["format"]) == FORMAT:
                    log.info("reference mesh cached at %s", path)
                    return Reference(data["points"].astype(np.float64), str(data["description"]), path)
        except (OSError, KeyError, ValueError) as exc:
            log.warning("%s: unreadable reference cache (%s); fusing it again", path, exc)
    log.info("fusing the reference mesh from %d frames of sensor depth (%s)", frames, path)
    mesh = fuse_reference_mesh(dataset, params, stride, registry)
    if len(mesh.vertices) == 0:
        return None
    buffer = io.BytesIO()
    np.savez_compressed(buffer, format=np.array(FORMAT), description=np.array(description),
                        points=mesh.vertices.astype(np.float32))
    atomic_write_bytes(path, buffer.getvalue())
    return Reference(mesh.vertices.astype(np.float32).astype(np.float64), description, path)


def mesh_agreement(a: Mesh, b: Mesh, threshold: float = 0.01, samples: int = 200_000, seed: int = 0) -> dict:
    """Precision / recall / F-score of mesh ``a`` against mesh ``b``: points sampled on each
    are within ``threshold`` of the other's surface (point-to-triangle distance)."""
    from smapkit.core.o3d import open3d
    from smapkit.evaluation.mesh import sample_mesh_points

    o3d = open3d()

    def distance_to(mesh: Mesh, points: np.ndarray) -> np.ndarray:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32)),
                            o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, np.uint32)))
        return scene.compute_distance(o3d.core.Tensor(np.ascontiguousarray(points, np.float32))).numpy()

    d_ab = distance_to(b, sample_mesh_points(a, samples, seed))
    d_ba = distance_to(a, sample_mesh_points(b, samples, seed + 1))
    precision, recall = float(np.mean(d_ab < threshold)), float(np.mean(d_ba < threshold))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": precision, "recall": recall, "fscore": fscore, "threshold_m": threshold,
            "median_m": float(np.median(np.concatenate([d_ab, d_ba])))}
