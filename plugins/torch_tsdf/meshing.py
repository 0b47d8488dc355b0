"""Vectorised marching cubes over allocated blocks, incremental between extractions.

The cubes of a block are those whose first corner is one of its voxels; their far corners
reach into the +x / +y / +z neighbour blocks. A cube is meshed only when all eight corners
have weight above ``min_weight``. Vertices are keyed by the grid edge they lie on, so the
pieces of neighbouring blocks share vertices after assembly.

:class:`IncrementalMesher` caches the triangles of every block; an extraction re-meshes
only the blocks whose voxels (or whose + neighbours' voxels) changed since the last one.
"""
from __future__ import annotations

import functools

import numpy as np
import torch

from smapkit.types import Mesh
from smapkit_plugins.torch_tsdf.hashing import BlockGrid
from smapkit_plugins.torch_tsdf.mc_table import CORNERS, EDGE_AXIS, EDGES, triangle_table

_VOXEL_BITS = 20
_VOXEL_OFFSET = 1 << (_VOXEL_BITS - 1)


def edge_keys(voxels: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """(..., 3) int64 global voxel indices and (...) axis -> (...) int64 keys of grid edges."""
    v = voxels + _VOXEL_OFFSET
    return (((v[..., 0] << (2 * _VOXEL_BITS)) | (v[..., 1] << _VOXEL_BITS) | v[..., 2]) << 2) | axis


@functools.lru_cache(maxsize=None)
def _tables(device: torch.device):
    table, counts = triangle_table()
    return (torch.as_tensor(table, device=device), torch.as_tensor(counts, device=device),
            torch.as_tensor(CORNERS, device=device), torch.as_tensor(EDGES, device=device),
            torch.as_tensor(EDGE_AXIS, device=device))


def _padded(grid: BlockGrid, slots: torch.Tensor):
    """TSDF, weight and colour of ``slots`` with one layer of the + neighbours:
    (M, B+1, B+1, B+1) twice and (M, B+1, B+1, B+1, 3); missing neighbours have weight 0."""
    B = grid.block_resolution
    dev = grid.device
    corners = _tables(dev)[2]
    neighbours = grid.find((grid.coords[slots][:, None, :] + corners[None]).reshape(-1, 3)).reshape(-1, 8)
    idx = torch.arange(B + 1, device=dev)
    which = (idx // B)
    local = idx % B
    wx, wy, wz = torch.meshgrid(which, which, which, indexing="ij")
    lx, ly, lz = torch.meshgrid(local, local, local, indexing="ij")
    nb = (wx + 2 * wy + 4 * wz).reshape(-1)                                   # (P,) which neighbour
    nslot = neighbours[:, nb]                                                 # (M, P)
    present = nslot >= 0
    nslot = nslot.clamp(min=0)
    lx, ly, lz = lx.reshape(-1), ly.reshape(-1), lz.reshape(-1)
    shape = (len(slots), B + 1, B + 1, B + 1)
    tsdf = grid.tsdf[nslot, lx, ly, lz].reshape(shape)
    weight = torch.where(present, grid.weight[nslot, lx, ly, lz], torch.zeros((), device=dev)).reshape(shape)
    color = grid.color[nslot, lx, ly, lz].reshape(shape + (3,))
    return tsdf, weight, color


def mesh_blocks(grid: BlockGrid, slots: torch.Tensor, min_weight: float = 0.0):
    """Marching cubes of the cubes of ``slots`` (M,).

    Returns:
        keys (T, 3) int64 edge keys of the triangle corners, positions (T, 3, 3) float32
        metres, colours (T, 3, 3) float32 and block slot (T,) int64 of each triangle.
    """
    table, counts, corners, edges, edge_axis = _tables(grid.device)
    B = grid.block_resolution
    tsdf, weight, color = _padded(grid, slots)
    dev = grid.device
    inside = tsdf < 0
    pattern = torch.zeros((len(slots), B, B, B), dtype=torch.int16, device=dev)
    low_weight = torch.full((len(slots), B, B, B), float("inf"), device=dev)
    for c, (cx, cy, cz) in enumerate(CORNERS.tolist()):
        pattern |= inside[:, cx:cx + B, cy:cy + B, cz:cz + B].to(torch.int16) << c
        low_weight = torch.minimum(low_weight, weight[:, cx:cx + B, cy:cy + B, cz:cz + B])
    active = (low_weight > min_weight) & (pattern > 0) & (pattern < 255)
    m, x, y, z = torch.nonzero(active, as_tuple=True)
    if len(m) == 0:
        return (torch.zeros((0, 3), dtype=torch.int64, device=dev), torch.zeros((0, 3, 3), device=dev),
                torch.zeros((0, 3, 3), device=dev), torch.zeros(0, dtype=torch.int64, device=dev))
    pat = pattern[m, x, y, z].to(torch.int64)
    tri = table[pat]                                                           # (A, 3T) edge ids
    used = torch.arange(tri.shape[1], device=dev)[None] < 3 * counts[pat][:, None]
    cube, col_in_tri = torch.nonzero(used, as_tuple=True)                      # one row per corner
    e = tri[cube, col_in_tri]
    bx, by, bz = m[cube], x[cube], y[cube]
    bz2 = z[cube]
    o0, o1 = corners[edges[e, 0]], corners[edges[e, 1]]                        # (K, 3)
    v0 = tsdf[bx, by + o0[:, 0], bz + o0[:, 1], bz2 + o0[:, 2]]
    v1 = tsdf[bx, by + o1[:, 0], bz + o1[:, 1], bz2 + o1[:, 2]]
    denom = v0 - v1
    t = (v0 / torch.where(denom.abs() > 1e-12, denom, torch.ones_like(denom))).clamp_(0.0, 1.0)
    t = torch.where(denom.abs() > 1e-12, t, torch.full_like(t, 0.5))
    c0 = color[bx, by + o0[:, 0], bz + o0[:, 1], bz2 + o0[:, 2]]
    c1 = color[bx, by + o1[:, 0], bz + o1[:, 1], bz2 + o1[:, 2]]
    voxel = grid.coords[slots[bx]] * B + torch.stack([by, bz, bz2], 1) + o0   # (K, 3) global index
    axis = edge_axis[e]
    pos = voxel.to(torch.float32)
    pos[torch.arange(len(e), device=dev), axis] += t
    pos = (pos * grid.voxel_size).reshape(-1, 3, 3)
    col = (c0 + t[:, None] * (c1 - c0)).reshape(-1, 3, 3)
    keys = edge_keys(voxel, axis).reshape(-1, 3)
    return keys, pos, col, slots[bx.reshape(-1, 3)[:, 0]]


def assemble(keys: torch.Tensor, pos: torch.Tensor, col: torch.Tensor) -> Mesh:
    """Triangles with per-corner keys -> an indexed :class:`Mesh` with shared vertices."""
    if len(keys) == 0:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)))
    unique, inverse = torch.unique(keys.reshape(-1), return_inverse=True)
    vertices = torch.zeros((len(unique), 3), dtype=pos.dtype, device=pos.device)
    colors = torch.zeros((len(unique), 3), dtype=col.dtype, device=col.device)
    vertices[inverse] = pos.reshape(-1, 3)
    colors[inverse] = col.reshape(-1, 3)
    tris = inverse.reshape(-1, 3)
    # a cube corner exactly on the surface can collapse a triangle to a line or a point
    keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return Mesh(vertices.cpu().numpy().astype(np.float64), tris[keep].cpu().numpy().astype(np.int64),
                colors.clamp(0.0, 1.0).cpu().numpy().astype(np.float64))


class IncrementalMesher:
    """Per-block triangle cache; :meth:`extract` re-meshes only what changed."""

    def __init__(self, min_weight: float = 0.0, chunk_blocks: int = 2048) -> None:
        self.min_weight = float(min_weight)
        self.chunk_blocks = int(chunk_blocks)
        self.reset()

    def reset(self) -> None:
        self._keys = self._pos = self._col = self._slot = None
        self.last_remeshed = 0

    def extract(self, grid: BlockGrid, full: bool = False) -> Mesh:
        """The mesh of the whole grid; ``full`` re-meshes every block (no cache)."""
        dev = grid.device
        n = len(grid)
        if full or self._keys is None:
            self.reset()
            remesh = torch.arange(n, device=dev)
            keep = None
        else:
            changed = torch.nonzero(grid.changed[:n], as_tuple=True)[0]
            remesh = self._affected(grid, changed)
            keep = torch.ones(grid.capacity, dtype=torch.bool, device=dev)
            keep[remesh] = False
        grid.changed[:] = False
        parts = [] if keep is None else [tuple(a[keep[self._slot]] for a in
                                               (self._keys, self._pos, self._col, self._slot))]
        for start in range(0, len(remesh), self.chunk_blocks):
            parts.append(mesh_blocks(grid, remesh[start:start + self.chunk_blocks], self.min_weight))
        if parts:
            self._keys, self._pos, self._col, self._slot = (torch.cat([p[i] for p in parts]) for i in range(4))
        else:
            self._keys, self._pos, self._col, self._slot = mesh_blocks(grid, remesh, self.min_weight)
        self.last_remeshed = int(len(remesh))
        return assemble(self._keys, self._pos, self._col)

    @staticmethod
    def _affected(grid: BlockGrid, changed: torch.Tensor) -> torch.Tensor:
        """Changed blocks plus their allocated - neighbours (whose cubes reach into them)."""
        if len(changed) == 0:
            return changed
        corners = _tables(grid.device)[2]
        around = (grid.coords[changed][:, None, :] - corners[None]).reshape(-1, 3)
        slots = grid.find(around)
        return torch.unique(slots[slots >= 0])
