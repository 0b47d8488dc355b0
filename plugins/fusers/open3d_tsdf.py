"""``fuser=open3d``: Open3D's voxel-block-grid TSDF with colour and marching-cubes meshing.

The map is an ``open3d.t.geometry.VoxelBlockGrid`` with the attributes ``tsdf``, ``weight``
and ``color`` (float RGB in [0, 1]), hashed in blocks of ``block_resolution``^3 voxels, as
in the paper's voxel-hashing TSDF (blocks of 8^3).

Choices (paper values from ANCHORS.md: voxel 0.01 m, truncation 0.15 m, depth 0.1-5 m, max
weight 64, blocks of 8^3):

- ``voxel_size = 0.02`` m, not the paper's 0.01 m: on CPU a 0.01 m grid has 8x the voxels
  to integrate and mesh, which costs seconds per keyframe on a 2-core machine.
  ``fuser=open3d_paper`` is the paper's preset (0.01 m).
- Bad input follows :mod:`smapkit_plugins.fusers.fusion_input` (shared with ``fuser=torch_tsdf``):
  bad frames are skipped and counted in :attr:`Open3DFuser.skipped`; ``edge_threshold`` and
  ``min_confidence`` drop depth-edge and low-confidence pixels (Open3D has no per-pixel
  weights, so the confidence cannot weight them). ``save``/``load`` keep the grid in ``map.npz``.
  A depth map so sparse that no valid pixel falls on Open3D's block-allocation grid (every
  4th pixel) is skipped as ``frames_too_sparse`` (Open3D would abort on it).
- ``sdf_trunc = 0.08`` m (4 voxels), not the paper's 0.15 m (7.5 voxels at 0.02 m): the wide
  band averages more of the poses' and the depth's error but fattens thin structures and
  smears surfaces across corners; a narrower one raised mesh precision on the synthetic rooms
  (``benchmarks/results/knobs_trunc.md``, ``vio_mapping_trunc.md``). Too narrow loses where the
  poses are off: 0.06 tied 0.08 with the VIO and lost more on the real HoloLens frames
  (``knobs_trunc.md``). ``fuser=open3d_paper`` keeps 0.15.
- ``max_weight = 64``: after each integration the weights of the touched blocks are clamped,
  so the TSDF becomes a running average that still follows a refined pose.
- ``block_count`` is only the initial hash-map capacity (it grows by itself); Open3D
  allocates it up front (about 10 MB per 1000 blocks of 8^3), so it starts small.
- :meth:`render_depth` ray-casts the extracted mesh (cached until the next integration)
  rather than ``VoxelBlockGrid.ray_cast``: on a test room with 0.04 m voxels the latter had a
  2 cm median and ~1 m 99th-percentile error, against 0.4 mm median for the mesh.
- :meth:`Open3DFuser.live_mesh` (observers' meshes, from a thread beside the one integrating)
  does not call Open3D's extraction, which meshes the whole grid holding the GIL: it meshes a
  torch mirror of the blocks changed since its last call
  (:mod:`smapkit_plugins.fusers.open3d_live`); integration waits only while they are copied.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import invert_pose, raycast_depth
from smapkit.core.interfaces import Fuser, PluginSpec
from smapkit.core.types import Mesh, PinholeCamera
from smapkit_plugins.fusers.fusion_input import FrameChecker, TSDFOptions, camera_for_depth, depth_edges, rgb_float

#: Open3D allocates voxel blocks from every 4th pixel of each row and column (its block
#: "touch" step) and raises when none of those is valid: such frames are skipped and counted
OPEN3D_TOUCH_STRIDE = 4


@dataclass
class Open3DFuserConfig(TSDFOptions):
    """Voxel-block-grid TSDF (Open3D)."""

    min_observations: int = 1
    """A voxel needs at least this many fused observations to be meshed."""
    block_count: int = 8192
    """Initial hash-map capacity in blocks; grows automatically."""
    device: str = "CPU:0"
    """Open3D device, e.g. "CPU:0" or "CUDA:0"."""


class Open3DFuser(Fuser):
    """TSDF fusion into an Open3D ``VoxelBlockGrid``; see the module docstring."""

    def __init__(self, config: Open3DFuserConfig | None = None) -> None:
        from smapkit.core.o3d import open3d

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
        self.checker = FrameChecker("fuser=open3d", cfg.depth_min, cfg.depth_max)
        # integrate, extract_mesh and live_mesh's copy take _lock; live_mesh takes _live_lock.
        # _version counts map changes; _touched: the blocks integrated since live_mesh's copy
        self._lock, self._live_lock = threading.Lock(), threading.Lock()
        self._version, self._live_version = 0, 0   # nothing fused: no live mesh
        self._mirror = None
        self._touched: list = []

    @property
    def skipped(self) -> dict[str, int]:
        """Counts of skipped frames and dropped pixels by reason."""
        return dict(self.checker.skipped)

    def reset(self) -> None:
        """Empty the map, keeping the settings (:class:`~smapkit.core.capabilities.ResettableFuser`);
        the skip counts start again too. Not while another thread integrates or meshes."""
        self.__init__(self.config)

    def integrate(self, depth: np.ndarray, image: np.ndarray, camera: PinholeCamera,
                  world_T_cam: np.ndarray, confidence: np.ndarray | None = None) -> None:
        """Fuse HxW float32 ``depth`` (0 = skip) with colours from ``image``.

        ``depth`` sets the resolution: ``camera`` is rescaled and ``image`` resized to it
        when their sizes differ. Gray images are fused as gray RGB. ``confidence`` (HxW in
        [0, 1]) only filters pixels (``min_confidence``): Open3D has no per-pixel weights.
        Frames with a non-rigid pose or no valid depth are skipped and counted.
        """
        cfg = self.config
        checked = self.checker.depth_and_valid(depth, world_T_cam)
        if checked is None:
            return  # (Open3D also aborts on a depth map that touches no block)
        depth, valid = checked
        h, w = depth.shape
        camera = camera_for_depth(camera, (h, w), "fuser=open3d")
        if confidence is not None and cfg.min_confidence > 0:
            conf = np.asarray(confidence, np.float32)
            if conf.shape != (h, w):
                conf = cv2.resize(conf, (w, h), interpolation=cv2.INTER_LINEAR)
            valid &= np.nan_to_num(conf) >= cfg.min_confidence
        if cfg.edge_threshold > 0:
            valid &= ~depth_edges(depth, valid, cfg.edge_threshold)
        if not valid.any():
            self.checker._skip("frames_no_valid_depth", "no pixel left after the outlier filters")
            return
        if not valid[::OPEN3D_TOUCH_STRIDE, ::OPEN3D_TOUCH_STRIDE].any():
            # Open3D allocates blocks from every 4th pixel and aborts when none is valid
            self.checker._skip("frames_too_sparse", f"no valid pixel on Open3D's {OPEN3D_TOUCH_STRIDE}-pixel "
                                                    "block-allocation grid (depth too sparse)")
            return
        depth = np.where(valid, depth, 0.0).astype(np.float32)
        color = rgb_float(image, w, h, "fuser=open3d")
        with self._lock:
            self._integrate(depth, color, camera, world_T_cam)

    def _integrate(self, depth: np.ndarray, color: np.ndarray, camera: PinholeCamera,
                   world_T_cam: np.ndarray) -> None:
        o3d, o3c, cfg = self._o3d, self._o3d.core, self.config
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
        if self._mirror is not None:
            self._touched.append(blocks.cpu().numpy())
        self._mesh, self._scene = None, None
        self._version += 1
        self.integrated += 1

    def _clamp_weights(self, blocks) -> None:
        """Clamp the weights of the blocks at ``blocks`` (M, 3) to ``max_weight``."""
        o3c = self._o3d.core
        indices, found = self._grid.hashmap().find(blocks)
        weight = self._grid.attribute("weight")
        limit = float(self.config.max_weight)
        if self._device.get_type() == o3c.Device.DeviceType.CPU:
            # numpy on a view of the grid's buffer: Open3D's tensor gather and scatter took
            # 83 % of integrate() on 2 CPU cores (tests/plugins/fusers: the same weights)
            rows = indices.numpy()[found.numpy()].astype(np.int64)
            view = weight.numpy()
            view[rows] = np.clip(view[rows], 0.0, limit)
            return
        indices = indices[found].to(o3c.int64)
        touched = weight[indices]
        weight[indices] = touched.reshape((-1,)).clip(0.0, limit).reshape(touched.shape)

    def extract_mesh(self) -> Mesh:
        """Marching-cubes surface with vertex colours in [0, 1] (empty when nothing is fused)."""
        with self._lock:
            return self._extract()

    def _extract(self) -> Mesh:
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

    def live_mesh(self) -> Mesh | None:
        """The surface for observers, or None when nothing was fused since the last call.
        Safe beside a thread that integrates: that waits only while the blocks integrated
        since the last call are copied into the torch mirror, which is then meshed
        incrementally without a lock (see :mod:`smapkit_plugins.fusers.open3d_live`: Open3D's
        vertices, smapkit's triangulation of each cube, unwelded)."""
        from smapkit_plugins.fusers.open3d_live import BlockMirror, copy_blocks

        with self._live_lock:
            with self._lock:
                if self._live_version == self._version:
                    return None
                if self._mirror is None:
                    cfg = self.config
                    self._mirror = BlockMirror(cfg.voxel_size, cfg.block_resolution,
                                               float(cfg.min_observations) - 0.5)
                    keys = None   # the first copy: every block
                else:   # the blocks integrated into since the last copy, once each
                    keys = np.unique(np.concatenate(self._touched), axis=0) if self._touched else []
                cpu = self._device.get_type() == self._o3d.core.Device.DeviceType.CPU
                copied = copy_blocks(self._grid, keys, cpu) if keys is None or len(keys) else None
                self._touched = []
                self._live_version = self._version
            if copied is not None:
                self._mirror.update(*copied)
            return self._mirror.mesh()

    def save(self, target) -> "Path":
        """Write the voxel-block grid to ``target`` (``.npz``, or a folder receiving ``map.npz``)."""
        from pathlib import Path

        target = Path(target)
        path = target if target.suffix == ".npz" else target / "map.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        self._grid.save(str(path))
        return path

    def load(self, source) -> None:
        """Replace the map by the grid saved at ``source`` (``.npz`` or a folder with ``map.npz``)."""
        from pathlib import Path

        source = Path(source)
        path = source if source.suffix == ".npz" else source / "map.npz"
        if not path.is_file():
            raise SmapkitError(f"{path}: no saved Open3D map there")
        try:
            with np.load(path) as data:
                saved = float(np.asarray(data["voxel_size"]).reshape(-1)[0])
        except (OSError, KeyError, ValueError) as exc:
            raise SmapkitError(f"{path}: not an Open3D voxel-block grid ({exc})") from None
        if abs(saved - self.config.voxel_size) > 1e-6 * self.config.voxel_size:
            raise SmapkitError(f"{path}: saved with voxel_size={saved}, this fuser has {self.config.voxel_size}")
        grid = self._o3d.t.geometry.VoxelBlockGrid.load(str(path))
        with self._live_lock, self._lock:
            self._grid = grid.to(self._device) if grid.hashmap().device != self._device else grid
            self._mesh, self._scene = None, None
            self._mirror, self._touched = None, []
            self._version += 1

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


SPEC = PluginSpec(name="open3d", config=Open3DFuserConfig,
                  description="Open3D VoxelBlockGrid TSDF with colour, marching-cubes mesh",
                  target=Open3DFuser)
