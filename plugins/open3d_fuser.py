"""``fuser=open3d``: Open3D's voxel-block-grid TSDF with colour and marching-cubes meshing.

The map is an ``open3d.t.geometry.VoxelBlockGrid`` with the attributes ``tsdf``, ``weight``
and ``color`` (float RGB in [0, 1]), hashed in blocks of ``block_resolution``^3 voxels, as
in the paper's voxel-hashing TSDF (blocks of 8^3).

Choices (paper values from ANCHORS.md: voxel 0.01 m, truncation 0.15 m, depth 0.1-5 m, max
weight 64, blocks of 8^3):

- ``voxel_size = 0.02`` m, not the paper's 0.01 m: on CPU a 0.01 m grid has 8x the voxels
  to integrate and mesh, which costs seconds per keyframe on a 2-core machine. Set 0.01 for
  the paper's preset.
- ``sdf_trunc = 0.15`` m, the paper's truncation in metres (7.5 voxels at 0.02 m). A wide
  band averages the centimetre-level noise of network depth; it fattens thin structures.
- ``max_weight = 64``: after each integration the weights of the touched blocks are clamped,
  so the TSDF becomes a running average that still follows a refined pose.
- ``block_count`` is only the initial hash-map capacity (it grows by itself); Open3D
  allocates it up front (about 10 MB per 1000 blocks of 8^3), so it starts small.
- :meth:`render_depth` ray-casts the extracted mesh (cached until the next integration)
  rather than ``VoxelBlockGrid.ray_cast``: on a test room with 0.04 m voxels the latter had a
  2 cm median and ~1 m 99th-percentile error, against 0.4 mm median for the mesh.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smapkit.errors import SmapkitError
from smapkit.geometry import invert_pose, raycast_depth
from smapkit.interfaces import Fuser, PluginSpec
from smapkit.types import Mesh, PinholeCamera


@dataclass
class Open3DFuserConfig:
    """Voxel-block-grid TSDF (Open3D)."""

    voxel_size: float = 0.02
    """Voxel edge in metres (the paper uses 0.01 on GPU)."""
    block_resolution: int = 8
    """Voxels per block edge (paper: 8)."""
    sdf_trunc: float = 0.15
    """Truncation distance of the signed distance, metres (paper: 0.15)."""
    depth_min: float = 0.1
    """Depth below this (metres) is not fused."""
    depth_max: float = 5.0
    """Depth above this (metres) is not fused."""
    max_weight: float = 64.0
    """Clamp of the per-voxel weight (paper: 64); 0 = no clamp."""
    min_observations: int = 1
    """A voxel needs at least this many fused observations to be meshed."""
    block_count: int = 8192
    """Initial hash-map capacity in blocks; grows automatically."""
    device: str = "CPU:0"
    """Open3D device, e.g. "CPU:0" or "CUDA:0"."""


class Open3DFuser(Fuser):
    """TSDF fusion into an Open3D ``VoxelBlockGrid``; see the module docstring."""

    def __init__(self, config: Open3DFuserConfig | None = None) -> None:
        from smapkit._o3d import open3d

        self.config = cfg = config or Open3DFuserConfig()
        if cfg.voxel_size <= 0 or cfg.sdf_trunc <= 0 or cfg.block_resolution <= 0:
            raise SmapkitError(f"fuser=open3d: voxel_size ({cfg.voxel_size}), sdf_trunc ({cfg.sdf_trunc}) "
                               f"and block_resolution ({cfg.block_resolution}) must be positive")
        if not 0 <= cfg.depth_min < cfg.depth_max:
            raise SmapkitError(f"fuser=open3d: need 0 <= depth_min < depth_max, got "
                               f"{cfg.depth_min} and {cfg.depth_max}")
        self._o3d = o3d = open3d()
        o3c = o3d.core
        try:
            self._device = o3c.Device(cfg.device)
        except Exception as exc:  # Open3D raises RuntimeError with its own text
            raise SmapkitError(f"fuser=open3d: device {cfg.device!r} is not usable ({exc}); "
                               "use e.g. device=CPU:0") from None
        self._grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=cfg.voxel_size, block_resolution=cfg.block_resolution,
            block_count=max(1, cfg.block_count), device=self._device)
        self._trunc_voxels = cfg.sdf_trunc / cfg.voxel_size
        self._mesh: Mesh | None = None
        self._scene = None
        self.integrated = 0

    def integrate(self, depth: np.ndarray, image: np.ndarray, camera: PinholeCamera,
                  world_T_cam: np.ndarray) -> None:
        """Fuse HxW float32 ``depth`` (0 = skip) with colours from ``image``.

        ``depth`` sets the resolution: ``camera`` is rescaled and ``image`` resized to it
        when their sizes differ. Gray images are fused as gray RGB.
        """
        o3d, o3c, cfg = self._o3d, self._o3d.core, self.config
        depth = np.asarray(depth, np.float32)
        if depth.ndim != 2:
            raise SmapkitError(f"fuser=open3d: depth must be HxW, got shape {depth.shape}")
        h, w = depth.shape
        if (camera.width, camera.height) != (w, h):
            camera = camera.scaled(w, h)
        valid = np.isfinite(depth) & (depth >= cfg.depth_min) & (depth <= cfg.depth_max)
        if not valid.any():
            return  # Open3D aborts on a depth map that touches no block
        depth = np.where(valid, depth, 0.0).astype(np.float32)
        color = _rgb_float(image, w, h)
        depth_t = o3d.t.geometry.Image(o3c.Tensor(depth, device=self._device))
        color_t = o3d.t.geometry.Image(o3c.Tensor(color, device=self._device))
        K = camera.K.copy()
        K[:2, 2] += 0.5  # Open3D samples pixel u at u + 0.5; smapkit's pixel centres sit at u
        K = o3c.Tensor(K, o3c.float64)
        cam_T_world = o3c.Tensor(invert_pose(world_T_cam), o3c.float64)
        blocks = self._grid.compute_unique_block_coordinates(
            depth_t, K, cam_T_world, 1.0, cfg.depth_max, self._trunc_voxels)
        if blocks.shape[0] == 0:
            return
        self._grid.integrate(blocks, depth_t, color_t, K, cam_T_world, 1.0, cfg.depth_max,
                             self._trunc_voxels)
        if cfg.max_weight > 0:
            self._clamp_weights(blocks)
        self._mesh, self._scene = None, None
        self.integrated += 1

    def _clamp_weights(self, blocks) -> None:
        """Clamp the weights of the blocks at ``blocks`` (M, 3) to ``max_weight``."""
        o3c = self._o3d.core
        indices, found = self._grid.hashmap().find(blocks)
        indices = indices[found].to(o3c.int64)
        weight = self._grid.attribute("weight")
        touched = weight[indices]
        weight[indices] = touched.reshape((-1,)).clip(0.0, float(self.config.max_weight)).reshape(touched.shape)

    def extract_mesh(self) -> Mesh:
        """Marching-cubes surface with vertex colours in [0, 1] (empty when nothing is fused)."""
        if self._mesh is None:
            if self._grid.hashmap().size() == 0:
                self._mesh = Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)))
            else:
                tmesh = self._grid.extract_triangle_mesh(
                    weight_threshold=float(self.config.min_observations) - 0.5).cpu()
                vertices = tmesh.vertex.positions.numpy().astype(np.float64)
                triangles = tmesh.triangle.indices.numpy().astype(np.int64)
                colors = (np.clip(tmesh.vertex.colors.numpy().astype(np.float64), 0.0, 1.0)
                          if "colors" in tmesh.vertex else None)
                self._mesh = Mesh(vertices, triangles, colors)
        return self._mesh

    def render_depth(self, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
        """HxW float32 z-depth of the fused surface seen from ``world_T_cam`` (0 = no hit)."""
        mesh = self.extract_mesh()
        if len(mesh.triangles) == 0:
            return np.zeros((camera.height, camera.width), np.float32)
        if self._scene is None:
            o3d = self._o3d
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32)),
                                o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, np.uint32)))
            self._scene = scene
        return raycast_depth(self._scene, camera, world_T_cam)


def _rgb_float(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """HxW or HxWx3 uint8 -> ``height`` x ``width`` x 3 float32 RGB in [0, 1]."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3:
        raise SmapkitError(f"fuser=open3d: image must be HxW or HxWx3, got shape {image.shape}")
    if image.shape[:2] != (height, width):
        shrink = image.shape[1] > width
        image = cv2.resize(image, (width, height),
                           interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    scale = 255.0 if image.dtype == np.uint8 else 1.0
    return np.ascontiguousarray(image.astype(np.float32) / scale)


SPEC = PluginSpec(name="open3d", config=Open3DFuserConfig,
                  description="Open3D VoxelBlockGrid TSDF with colour, marching-cubes mesh",
                  target=Open3DFuser)
