"""``fuser=torch_tsdf``: smapkit's own voxel-hashing TSDF on torch tensors (CPU or CUDA).

The map is a :class:`~smapkit_plugins.fusers.torch_tsdf.hashing.BlockGrid` (a growing hash of
8^3-voxel blocks: memory grows with the observed surface, not a bounding box). Each
``integrate`` allocates only the blocks within the truncation band of the depth frustum
and updates their voxels (capped running average of TSDF, colour and weight; optional
per-pixel weights from the MVS confidence). ``extract_mesh`` runs vectorised marching
cubes and re-meshes only the blocks changed since the last extraction. ``render_depth``
ray-casts the extracted mesh (default) or the volume itself. ``live_mesh`` is the same
incremental extraction for observers, from another thread while ``integrate`` runs: it holds
integration back only while it copies the changed blocks, one chunk at a time (torch releases
the GIL in the marching cubes). ``save`` / ``load`` keep the
map in ``map.npz`` (the checkpoint interface of :mod:`smapkit.mapping.resume`); ``resampled``
gives the map at another voxel size (to mesh it again at another resolution).

Defaults match ``fuser=open3d`` (0.02 m voxels on CPU); ``fuser=torch_tsdf_paper`` is the
paper's 0.01 m. Every step is the same torch code on every device: ``device=cuda`` runs it
on a GPU.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import Fuser
from smapkit.core.types import Mesh, PinholeCamera
from smapkit_plugins.fusers.fusion_input import FrameChecker, TSDFOptions, camera_for_depth, depth_edges, rgb_float
from smapkit_plugins.fusers.torch_tsdf.hashing import BlockGrid
from smapkit_plugins.fusers.torch_tsdf.integrate import integrate_depth
from smapkit_plugins.fusers.torch_tsdf.meshing import IncrementalMesher
from smapkit_plugins.fusers.torch_tsdf.raycast import raycast, sample_tsdf

log = logging.getLogger(__name__)
MAP_FORMAT = "smapkit-torch-tsdf-1"


@dataclass
class TorchTSDFConfig(TSDFOptions):
    """Voxel-hashing TSDF on torch."""

    min_weight: float = 0.0
    """Voxels need a weight above this to be meshed or hit by rays."""
    confidence_weight: bool = False
    """Weight each pixel by the MVS confidence (when the MVS gives one) instead of 1."""
    map_consistency: float = 0.0
    """Drop pixels whose surface point lies where the map already holds free space: TSDF there
    above this (in truncation units, e.g. 0.9) with every neighbouring voxel's weight at least
    ``consistency_weight`` (0 = off). Only allocated blocks know free space, so this catches
    points up to about a truncation plus a block in front of known surfaces, not far ones."""
    consistency_weight: float = 4.0
    """Weight a voxel needs before map_consistency trusts it."""
    mesh_tolerance: float = 0.0
    """An incremental extraction re-meshes a block once its TSDF has moved this many metres
    (of surface motion) since the block was last meshed, or a voxel in it is observed for the
    first time (0 = any change; extract_mesh(full=True) is always exact)."""
    alloc_stride: int = 1
    """Use every n-th pixel (both directions) to allocate blocks; 1 = all."""
    render: str = "mesh"
    """render_depth by ray casting the extracted "mesh" (Open3D, fast on CPU) or the "volume"
    (the same torch code on every device; slower on CPU)."""
    device: str = "cpu"
    """torch device of the map, e.g. "cpu" or "cuda"."""


class TorchTSDFFuser(Fuser):
    """TSDF fusion into a torch voxel-block hash; see the module docstring."""

    name = "fuser=torch_tsdf"

    def __init__(self, config: TorchTSDFConfig | None = None) -> None:
        self.config = cfg = config or TorchTSDFConfig()
        if cfg.voxel_size <= 0 or cfg.sdf_trunc <= 0:
            raise SmapkitError(f"{self.name}: voxel_size ({cfg.voxel_size}) and sdf_trunc ({cfg.sdf_trunc}) "
                               "must be positive")
        if not 1 <= cfg.block_resolution <= 32:
            raise SmapkitError(f"{self.name}: block_resolution must be in [1, 32], got {cfg.block_resolution}")
        if not 0 <= cfg.depth_min < cfg.depth_max:
            raise SmapkitError(f"{self.name}: need 0 <= depth_min < depth_max, got "
                               f"{cfg.depth_min} and {cfg.depth_max}")
        if cfg.render not in ("volume", "mesh"):
            raise SmapkitError(f"{self.name}: render must be 'volume' or 'mesh', got {cfg.render!r}")
        try:
            self.device = torch.device(cfg.device)
            torch.zeros(1, device=self.device)
        except (RuntimeError, AssertionError) as exc:
            raise SmapkitError(f"{self.name}: device {cfg.device!r} is not usable ({str(exc).splitlines()[0]}); "
                               "use e.g. device=cpu") from None
        self.grid = BlockGrid(cfg.voxel_size, cfg.block_resolution, self.device)
        self.mesher = IncrementalMesher(cfg.min_weight, tolerance=cfg.mesh_tolerance, truncation=cfg.sdf_trunc)
        self.checker = FrameChecker(self.name, cfg.depth_min, cfg.depth_max)
        self._mesh: Mesh | None = None
        self._scene = None
        self.integrated = 0
        # integrate and the grid reads of an extraction take _lock; extractions (the mesh
        # cache) take _mesh_lock, then _lock only to copy. _version counts map changes.
        self._lock, self._mesh_lock = threading.Lock(), threading.Lock()
        self._version, self._mesh_version, self._live_version = 0, -1, 0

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

        ``depth`` sets the resolution: ``camera`` is rescaled and ``image`` (and
        ``confidence``, HxW in [0, 1]) resized to it. Frames with a non-rigid pose or no
        valid depth are skipped and counted in :attr:`skipped`.
        """
        cfg = self.config
        checked = self.checker.depth_and_valid(depth, world_T_cam)
        if checked is None:
            return
        depth, valid = checked
        h, w = depth.shape
        camera = camera_for_depth(camera, (h, w), self.name)
        color = rgb_float(image, w, h, self.name)
        weight = None
        if confidence is not None:
            conf = np.asarray(confidence, np.float32)
            if conf.ndim != 2:
                raise SmapkitError(f"{self.name}: confidence must be HxW, got shape {conf.shape}")
            if conf.shape != (h, w):
                import cv2
                conf = cv2.resize(conf, (w, h), interpolation=cv2.INTER_LINEAR)
            conf = np.where(np.isfinite(conf), np.clip(conf, 0.0, 1.0), 0.0).astype(np.float32)
            if cfg.min_confidence > 0:
                valid &= conf >= cfg.min_confidence
            if cfg.confidence_weight:
                valid &= conf > 0
                weight = conf
        if cfg.edge_threshold > 0:
            valid &= ~depth_edges(depth, valid, cfg.edge_threshold)
        with self._lock:
            self._integrate(depth, valid, color, weight, camera, world_T_cam)

    def _integrate(self, depth, valid, color, weight, camera, world_T_cam) -> None:
        cfg, dev = self.config, self.device
        if cfg.map_consistency > 0 and len(self.grid) and valid.any():
            valid &= ~self._contradicts_map(depth, valid, camera, world_T_cam)
        if not valid.any():
            self.checker._skip("frames_no_valid_depth", "no pixel left after the outlier filters")
            return
        updated = integrate_depth(
            self.grid, torch.as_tensor(depth, device=dev), torch.as_tensor(valid, device=dev),
            torch.as_tensor(color, device=dev), None if weight is None else torch.as_tensor(weight, device=dev),
            torch.as_tensor(camera.K, dtype=torch.float32, device=dev),
            torch.as_tensor(world_T_cam, dtype=torch.float32, device=dev),
            cfg.sdf_trunc, cfg.max_weight, max(1, int(cfg.alloc_stride)))
        if updated:
            self._version += 1
        self.integrated += 1

    def _contradicts_map(self, depth: np.ndarray, valid: np.ndarray, camera: PinholeCamera,
                         world_T_cam: np.ndarray) -> np.ndarray:
        """HxW bool: valid pixels whose 3D point falls in well-observed free space of the map."""
        from smapkit_plugins.fusers.torch_tsdf.integrate import camera_points

        dev, cfg = self.device, self.config
        pts = camera_points(torch.as_tensor(depth, device=dev),
                            torch.as_tensor(camera.K, dtype=torch.float32, device=dev))
        mask = torch.as_tensor(valid, device=dev)
        pose = torch.as_tensor(world_T_cam, dtype=torch.float32, device=dev)
        world = pts[mask] @ pose[:3, :3].T + pose[:3, 3]
        tsdf, trusted, _ = sample_tsdf(self.grid, world, cfg.consistency_weight - 1e-6)
        bad = torch.zeros_like(mask)
        bad[mask] = trusted & (tsdf > cfg.map_consistency)
        n_bad = int(bad.sum())
        if n_bad:
            self.checker.skipped["pixels_contradicting_map"] += n_bad
        return bad.cpu().numpy()

    def extract_mesh(self, full: bool = False, weld: bool = False) -> Mesh:
        """Marching-cubes surface, vertex-coloured in [0, 1]; only blocks changed since the
        last call are re-meshed (``full`` re-meshes everything). Vertices on block faces are
        stored once per block unless ``weld`` merges them (a sort of all vertices). Safe to
        call while another thread integrates (see :meth:`live_mesh`)."""
        with self._mesh_lock:
            return self._extract(full, weld)

    def live_mesh(self) -> Mesh | None:
        """The current surface for observers (as :meth:`extract_mesh`), or None when the map
        has not changed since the last call. Made for a thread beside the one integrating:
        :meth:`integrate` waits only while the changed blocks are chosen and copied, a chunk
        at a time; the marching cubes run outside the lock."""
        with self._mesh_lock:
            if self._live_version == self._version:
                return None
            mesh = self._extract(False, False)
            self._live_version = self._mesh_version
            return mesh

    def _extract(self, full: bool, weld: bool) -> Mesh:
        """Under ``_mesh_lock``."""
        version = self._version   # read first: a change during the extraction invalidates it
        if weld:
            return self.mesher.extract(self.grid, full=full, weld=True, lock=self._lock)
        if self._mesh is None or full or self._mesh_version != version:
            self._mesh = self.mesher.extract(self.grid, full=full, lock=self._lock)
            self._mesh_version = version
        return self._mesh

    def render_depth(self, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
        """HxW float32 z-depth of the fused surface seen from ``world_T_cam`` (0 = no hit)."""
        if self.config.render == "mesh":
            return self._render_mesh(camera, world_T_cam)
        return self.render(camera, world_T_cam)[0]

    def render(self, camera: PinholeCamera, world_T_cam: np.ndarray,
               normals: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Ray-cast ``(depth HxW float32, normals HxWx3 float32 or None)`` from the volume."""
        cfg, dev = self.config, self.device
        out = raycast(self.grid, torch.as_tensor(camera.K, dtype=torch.float32, device=dev),
                      torch.as_tensor(world_T_cam, dtype=torch.float32, device=dev), camera.height,
                      camera.width, cfg.sdf_trunc, cfg.depth_min, cfg.depth_max, cfg.min_weight, normals)
        if normals:
            return out[0].cpu().numpy(), out[1].cpu().numpy()
        return out.cpu().numpy(), None

    def _render_mesh(self, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
        from smapkit.core.o3d import open3d
        from smapkit.core.geometry import raycast_depth

        mesh = self.extract_mesh()
        if len(mesh.triangles) == 0:
            return np.zeros((camera.height, camera.width), np.float32)
        if self._scene is None or self._scene[0] is not mesh:
            o3d = open3d()
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32)),
                                o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, np.uint32)))
            self._scene = (mesh, scene)
        return raycast_depth(self._scene[1], camera, world_T_cam)

    # --- persistence ---------------------------------------------------------------------
    def save(self, target: str | Path) -> Path:
        """Write the map (blocks, voxels, config) to ``target``: a ``.npz`` file, or a folder
        that receives ``map.npz``. Returns the file written."""
        import io

        from smapkit.io.atomic import atomic_write_bytes

        path = _map_file(target)
        state = {k: v.numpy() for k, v in self.grid.state().items()}
        buffer = io.BytesIO()
        np.savez_compressed(buffer, format=np.array(MAP_FORMAT), config=np.array(repr(asdict(self.config))),
                            **state)
        atomic_write_bytes(path, buffer.getvalue())
        return path

    def load(self, source: str | Path) -> None:
        """Replace the map by the one saved at ``source`` (``.npz`` or a folder holding
        ``map.npz``); its voxel size and block resolution must be this fuser's (to change
        them, load into a fuser configured like the saved one and call :meth:`resampled`)."""
        import ast

        path = _map_file(source)
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["format"]) != MAP_FORMAT:
                    raise ValueError(f"format {data['format']!s}, expected {MAP_FORMAT}")
                saved = ast.literal_eval(str(data["config"]))
                arrays = {k: torch.from_numpy(data[k]) for k in ("coords", "tsdf", "weight", "color")}
        except (OSError, KeyError, ValueError, SyntaxError) as exc:
            raise SmapkitError(f"{path}: not a torch_tsdf map ({exc})") from None
        cfg = self.config
        if (cfg.voxel_size, cfg.block_resolution) != (saved["voxel_size"], saved["block_resolution"]):
            raise SmapkitError(f"{path}: saved with voxel_size={saved['voxel_size']} and block_resolution="
                               f"{saved['block_resolution']}, this fuser has {cfg.voxel_size} and "
                               f"{cfg.block_resolution}; load it with those and use resampled()")
        with self._mesh_lock, self._lock:
            try:
                self.grid.load_state(**arrays)
            except ValueError as exc:
                raise SmapkitError(f"{path}: {exc}") from None
            self.mesher.reset()
            self._mesh, self._scene = None, None
            self._version += 1

    @classmethod
    def from_file(cls, source: str | Path) -> "TorchTSDFFuser":
        """A fuser with the saved configuration and map of ``source``."""
        import ast

        path = _map_file(source)
        try:
            with np.load(path, allow_pickle=False) as data:
                saved = ast.literal_eval(str(data["config"]))
        except (OSError, KeyError, ValueError, SyntaxError) as exc:
            raise SmapkitError(f"{path}: not a torch_tsdf map ({exc})") from None
        known = {f.name for f in fields(TorchTSDFConfig)}
        fuser = cls(TorchTSDFConfig(**{k: v for k, v in saved.items() if k in known}))
        fuser.load(path)
        return fuser

    def resampled(self, voxel_size: float, chunk: int = 262_144) -> "TorchTSDFFuser":
        """A new fuser whose grid at ``voxel_size`` holds this map trilinearly resampled
        (voxels whose 8 source neighbours are all observed); weights and colours carry over."""
        from dataclasses import replace

        other = type(self)(replace(self.config, voxel_size=float(voxel_size)))
        grid, new = self.grid, other.grid
        if len(grid) == 0:
            return other
        B, dev = new.block_resolution, self.device
        # candidate blocks: the new blocks that contain an old voxel centre
        src = (grid.coords[:, None, :] * grid.block_resolution
               + _local_grid(grid.block_resolution, dev).reshape(1, -1, 3)).reshape(-1, 3)
        observed = grid.weight[: len(grid)].reshape(-1) > 0
        centres = src[observed].to(torch.float32) * grid.voxel_size
        blocks = torch.unique(torch.floor(centres / new.block_size).to(torch.int64), dim=0)
        slots = new.allocate(blocks)
        local = _local_grid(B, dev).reshape(-1, 3)
        per_chunk = max(1, chunk // B ** 3)
        for start in range(0, len(slots), per_chunk):
            s = slots[start:start + per_chunk]
            pts = ((new.coords[s][:, None, :] * B + local[None]).to(torch.float32) * new.voxel_size).reshape(-1, 3)
            tsdf, ok, _, color = sample_tsdf(grid, pts, self.config.min_weight, with_color=True)
            wsrc = _nearest_weight(grid, pts)
            shape = (len(s), B, B, B)
            new.tsdf[s] = torch.where(ok, tsdf, torch.ones_like(tsdf)).reshape(shape)
            new.weight[s] = torch.where(ok, wsrc, torch.zeros_like(wsrc)).reshape(shape)
            new.color[s] = color.reshape(shape + (3,))
            new.pending[s] = float("inf")
        return other


def _map_file(target: str | Path) -> Path:
    target = Path(target)
    return target if target.suffix == ".npz" else target / "map.npz"


def _local_grid(B: int, device) -> torch.Tensor:
    """(B, B, B, 3) int64 local voxel indices."""
    r = torch.arange(B, device=device)
    return torch.stack(torch.meshgrid(r, r, r, indexing="ij"), -1)


def _nearest_weight(grid: BlockGrid, points: torch.Tensor) -> torch.Tensor:
    """(N,) weight of the voxel nearest to each of the (N, 3) points (0 where unallocated)."""
    B = grid.block_resolution
    vox = torch.round(points / grid.voxel_size).to(torch.int64)
    block = torch.div(vox, B, rounding_mode="floor")
    local = vox - block * B
    slot = grid.find(block)
    w = grid.weight[slot.clamp(min=0), local[:, 0], local[:, 1], local[:, 2]]
    return torch.where(slot >= 0, w, torch.zeros_like(w))
