"""Observers' meshes of ``fuser=open3d`` off the fusion thread: a torch mirror of the changed blocks.

Open3D's ``VoxelBlockGrid.extract_triangle_mesh`` meshes every block of the grid and holds
Python's GIL while it runs (measured: a thread beside it did not run for 450 of its 465 ms),
so calling it from a background thread would stall tracking and the networks as much as
calling it inline. Its API has no extraction of a subset of blocks either.

:class:`BlockMirror` therefore keeps a copy of the grid in a torch
:class:`~smapkit_plugins.fusers.torch_tsdf.hashing.BlockGrid`: each update copies only the
blocks Open3D integrated into since the previous one (the fuser records them; copying is the
only part that holds integration back), and the mirror is meshed by ``torch_tsdf``'s
incremental marching cubes (:class:`~smapkit_plugins.fusers.torch_tsdf.meshing.IncrementalMesher`:
only changed blocks and their neighbours, the GIL released), with no lock.

The mirror's mesh has the vertices of Open3D's own (the same positions, colours to float32
rounding, as many triangles: tests/plugins/fusers/test_open3d_live.py), but its cube polygons
are triangulated by smapkit's table, not Open3D's, and block-face vertices are stored once
per block (unwelded). It is for observers: the final mesh of a run is Open3D's own full
extraction. The mirror costs a second copy of the map's voxels while it is in use.
"""
from __future__ import annotations

import numpy as np
import torch

from smapkit.core.types import Mesh
from smapkit_plugins.fusers.torch_tsdf.hashing import BlockGrid
from smapkit_plugins.fusers.torch_tsdf.meshing import IncrementalMesher

#: Open3D stores colours integrated from [0, 1] images multiplied by 255 (its extraction divides)
OPEN3D_COLOR_SCALE = 255.0


class BlockMirror:
    """A torch copy of some of an Open3D voxel-block grid's blocks, meshed incrementally."""

    def __init__(self, voxel_size: float, block_resolution: int, min_weight: float) -> None:
        self.grid = BlockGrid(voxel_size, block_resolution)
        self.mesher = IncrementalMesher(min_weight)

    def update(self, keys: np.ndarray, tsdf: np.ndarray, weight: np.ndarray, color: np.ndarray) -> None:
        """Replace (or add) the blocks ``keys`` (M, 3) by their Open3D voxels: ``tsdf`` and
        ``weight`` (M, B, B, B[, 1]) and ``color`` (M, B, B, B, 3), indexed [z, y, x] as Open3D
        stores them."""
        if len(keys) == 0:
            return
        B = self.grid.block_resolution
        slots = self.grid.allocate(torch.as_tensor(np.asarray(keys), dtype=torch.int64))
        zyx = (0, 3, 2, 1)
        self.grid.tsdf[slots] = torch.as_tensor(tsdf).reshape(-1, B, B, B).permute(*zyx)
        self.grid.weight[slots] = torch.as_tensor(weight).reshape(-1, B, B, B).permute(*zyx)
        self.grid.color[slots] = torch.as_tensor(color).reshape(-1, B, B, B, 3).permute(*zyx, 4) / OPEN3D_COLOR_SCALE
        self.grid.pending[slots] = float("inf")   # re-mesh these (and their neighbours)

    def mesh(self, full: bool = False) -> Mesh:
        """The mirror's surface; only blocks updated since the last call are re-meshed."""
        return self.mesher.extract(self.grid, full=full)


def copy_blocks(grid, keys, device_is_cpu: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(keys, tsdf, weight, color)`` numpy copies of the blocks ``keys`` ((M, 3) int32 numpy,
    unique, allocated; None: every block) of the Open3D ``grid``."""
    from smapkit.core.o3d import open3d

    o3c = open3d().core
    hashmap = grid.hashmap()
    if keys is None:
        rows = hashmap.active_buf_indices().to(o3c.int64)
        keys = hashmap.key_tensor()[rows]
    else:
        keys = o3c.Tensor(np.ascontiguousarray(keys, np.int32), device=hashmap.device)
        rows, _ = hashmap.find(keys)
        rows = rows.to(o3c.int64)
    out = [keys.cpu().numpy()]
    for name in ("tsdf", "weight", "color"):
        attr = grid.attribute(name)
        if device_is_cpu:   # numpy views: Open3D's tensor gather is slow on CPU
            out.append(attr.numpy()[rows.numpy()])
        else:
            out.append(attr[rows].cpu().numpy())
    return tuple(out)
