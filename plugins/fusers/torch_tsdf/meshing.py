"""Vectorised marching cubes over allocated blocks, incremental between extractions.

The cubes of a block are those whose first corner is one of its voxels; their far corners
reach into the +x / +y / +z neighbour blocks. A cube is meshed only when all eight corners
have weight above ``min_weight``. Each block owns its vertices (a vertex on a block face is
stored once per block using it, so a block's piece can be replaced alone); vertices are keyed
by the grid edge they lie on, and ``weld`` merges the copies into one.

:class:`IncrementalMesher` caches the triangles of every block; an extraction re-meshes
only the blocks whose voxels (or whose + neighbours' voxels) changed since the last one: a
voxel observed for the first time, or with ``tolerance`` > 0, a TSDF that moved more than
``tolerance`` metres (of surface motion) from the value it had when its block was last
meshed (a float16 snapshot per voxel); 0 = any change.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from smapkit.core.types import Mesh
from smapkit_plugins.fusers.torch_tsdf.hashing import BlockGrid
from smapkit_plugins.fusers.torch_tsdf.mc_table import CORNERS, EDGE_AXIS, EDGES, triangle_table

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


def _neighbours(grid: BlockGrid, slots: torch.Tensor) -> torch.Tensor:
    """(M, 8) slots of each block's + neighbours by corner offset (column 0: itself), -1 if absent."""
    corners = _tables(grid.device)[2]
    return grid.find((grid.coords[slots][:, None, :] + corners[None]).reshape(-1, 3)).reshape(-1, 8)


def _padded(src: torch.Tensor, neighbours: torch.Tensor, fill: float) -> torch.Tensor:
    """(M, B+1, B+1, B+1) values of ``src`` (capacity, B, B, B) for the blocks of
    ``neighbours[:, 0]`` plus one layer from their + neighbours (``fill`` where absent)."""
    B = src.shape[1]
    present = neighbours >= 0
    nb = neighbours.clamp(min=0)
    out = torch.full((len(nb), B + 1, B + 1, B + 1), fill, dtype=src.dtype, device=src.device)
    out[:, :B, :B, :B] = src[nb[:, 0]]
    faces = {1: (B, slice(B), slice(B)), 2: (slice(B), B, slice(B)), 3: (B, B, slice(B)),
             4: (slice(B), slice(B), B), 5: (B, slice(B), B), 6: (slice(B), B, B), 7: (B, B, B)}
    for c, (x, y, z) in faces.items():
        # the neighbour's first layer: index 0 where this block's index is B
        part = src[:, 0 if x == B else x, 0 if y == B else y, 0 if z == B else z][nb[:, c]]
        keep = present[:, c].view(-1, *([1] * (part.dim() - 1)))
        out[:, x, y, z] = torch.where(keep, part, torch.full_like(part, fill))
    return out


@dataclass
class MeshPieces:
    """Marching-cubes output of some blocks; every vertex belongs to one block (vertices on a
    block face appear once per block that uses them; ``keys`` identify them across blocks).

    Attributes:
        positions (V, 3) float32 metres, colors (V, 3) float32, keys (V,) int64 grid-edge keys,
        vertex_slot (V,) int64 owning block, triangles (T, 3) int64 into the vertices,
        triangle_slot (T,) int64 owning block.
    """

    positions: torch.Tensor
    colors: torch.Tensor
    keys: torch.Tensor
    vertex_slot: torch.Tensor
    triangles: torch.Tensor
    triangle_slot: torch.Tensor

    @classmethod
    def empty(cls, device) -> "MeshPieces":
        z = functools.partial(torch.zeros, device=device)
        return cls(z((0, 3)), z((0, 3)), z(0, dtype=torch.int64), z(0, dtype=torch.int64),
                   z((0, 3), dtype=torch.int64), z(0, dtype=torch.int64))

    def keep(self, vertex_mask: torch.Tensor, triangle_mask: torch.Tensor) -> "MeshPieces":
        """The pieces with only the masked vertices and triangles (which must use only them)."""
        new_index = torch.cumsum(vertex_mask.to(torch.int64), 0) - 1
        return MeshPieces(self.positions[vertex_mask], self.colors[vertex_mask], self.keys[vertex_mask],
                          self.vertex_slot[vertex_mask], new_index[self.triangles[triangle_mask]],
                          self.triangle_slot[triangle_mask])

    @staticmethod
    def cat(parts: list["MeshPieces"]) -> "MeshPieces":
        offset, tris = 0, []
        for part in parts:
            tris.append(part.triangles + offset)
            offset += len(part.positions)
        return MeshPieces(*(torch.cat([getattr(p, f) for p in parts]) for f in
                            ("positions", "colors", "keys", "vertex_slot")),
                          torch.cat(tris), torch.cat([p.triangle_slot for p in parts]))


def mesh_blocks(grid: BlockGrid, slots: torch.Tensor, min_weight: float = 0.0) -> MeshPieces:
    """Marching cubes of the cubes of ``slots`` (M,)."""
    table, counts, corners, edges, edge_axis = _tables(grid.device)
    B = grid.block_resolution
    dev = grid.device
    neighbours = _neighbours(grid, slots)
    tsdf = _padded(grid.tsdf, neighbours, 1.0)
    weight = _padded(grid.weight, neighbours, 0.0)
    inside = tsdf < 0
    pattern = torch.zeros((len(slots), B, B, B), dtype=torch.int16, device=dev)
    low_weight = torch.full((len(slots), B, B, B), float("inf"), device=dev)
    for c, (cx, cy, cz) in enumerate(CORNERS.tolist()):
        pattern |= inside[:, cx:cx + B, cy:cy + B, cz:cz + B].to(torch.int16) << c
        low_weight = torch.minimum(low_weight, weight[:, cx:cx + B, cy:cy + B, cz:cz + B])
    active = (low_weight > min_weight) & (pattern > 0) & (pattern < 255)
    m, x, y, z = torch.nonzero(active, as_tuple=True)
    if len(m) == 0:
        return MeshPieces.empty(dev)
    pat = pattern[m, x, y, z].to(torch.int64)
    tri = table[pat]                                                           # (A, 3T) edge ids
    used = torch.arange(tri.shape[1], device=dev)[None] < 3 * counts[pat][:, None]
    cube, col_in_tri = torch.nonzero(used, as_tuple=True)                      # one row per corner
    e = tri[cube, col_in_tri]
    # one vertex per (block, grid edge): the edge's first corner in the padded block, and axis
    P = B + 1
    first_corner = torch.stack([x[cube], y[cube], z[cube]], 1) + corners[edges[e, 0]]   # (K, 3)
    lin = (first_corner[:, 0] * P + first_corner[:, 1]) * P + first_corner[:, 2]
    per_block = 3 * P ** 3
    unique, inverse = torch.unique(m[cube] * per_block + lin * 3 + edge_axis[e], return_inverse=True)
    block, lin, axis = unique // per_block, (unique // 3) % P ** 3, unique % 3
    step = torch.tensor([P * P, P, 1], device=dev)[axis]
    flat = tsdf.view(-1)
    v0, v1 = flat[block * P ** 3 + lin], flat[block * P ** 3 + lin + step]
    denom = v0 - v1
    ok = denom.abs() > 1e-12
    t = torch.where(ok, v0 / torch.where(ok, denom, torch.ones_like(denom)), torch.full_like(v0, 0.5)).clamp_(0, 1)
    p0 = torch.stack([lin // (P * P), (lin // P) % P, lin % P], 1)
    p1 = p0 + torch.nn.functional.one_hot(axis, 3)
    c0 = _corner_colors(grid, neighbours, block, p0)
    c1 = _corner_colors(grid, neighbours, block, p1)
    voxel = grid.coords[slots[block]] * B + p0                                 # (V, 3) global index
    pos = voxel.to(torch.float32)
    pos[torch.arange(len(pos), device=dev), axis] += t
    triangles = inverse.reshape(-1, 3)
    # a cube corner exactly on the surface can collapse a triangle to a line or a point
    proper = (triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2]) \
        & (triangles[:, 0] != triangles[:, 2])
    return MeshPieces(pos * grid.voxel_size, c0 + t[:, None] * (c1 - c0), edge_keys(voxel, axis), slots[block],
                      triangles[proper], slots[m[cube].reshape(-1, 3)[:, 0]][proper])


def _corner_colors(grid: BlockGrid, neighbours: torch.Tensor, block: torch.Tensor,
                   padded_index: torch.Tensor) -> torch.Tensor:
    """(K, 3) colours at (K, 3) indices in [0, B] of the padded blocks ``block`` (K,)."""
    B = grid.block_resolution
    over = padded_index >= B
    which = over[:, 0].long() + 2 * over[:, 1].long() + 4 * over[:, 2].long()
    local = padded_index - B * over.long()
    slot = neighbours[block, which].clamp(min=0)
    lin = ((slot * B + local[:, 0]) * B + local[:, 1]) * B + local[:, 2]
    return grid.color.view(-1, 3)[lin]


def to_mesh(pieces: MeshPieces, weld: bool = False) -> Mesh:
    """A :class:`Mesh` of ``pieces``; ``weld`` merges the copies of block-face vertices into one
    (a closed surface is then closed across blocks too; costs a sort of all vertices)."""
    positions, colors, triangles = pieces.positions, pieces.colors, pieces.triangles
    if weld and len(positions):
        unique, inverse = torch.unique(pieces.keys, return_inverse=True)
        first = torch.zeros(len(unique), dtype=torch.int64, device=positions.device)
        first[inverse] = torch.arange(len(inverse), device=positions.device)
        positions, colors, triangles = positions[first], colors[first], inverse[triangles]
    return Mesh(positions.cpu().numpy().astype(np.float64), triangles.cpu().numpy(),
                colors.clamp(0.0, 1.0).cpu().numpy().astype(np.float64))


class IncrementalMesher:
    """Per-block mesh cache; :meth:`extract` re-meshes only what changed: no step of an
    extraction sorts the whole mesh (unless ``weld``)."""

    def __init__(self, min_weight: float = 0.0, chunk_blocks: int = 2048, tolerance: float = 0.0,
                 truncation: float = 1.0) -> None:
        self.min_weight = float(min_weight)
        # in TSDF units; below 1e-6 is rounding noise of the running average
        self.threshold = max(float(tolerance) / float(truncation), 1e-6)
        self.chunk_blocks = int(chunk_blocks)
        self.reset()

    def reset(self) -> None:
        self._pieces: MeshPieces | None = None
        self._snapshot: torch.Tensor | None = None   # TSDF (float16) of every block when last meshed
        self.last_remeshed = 0

    def extract(self, grid: BlockGrid, full: bool = False, weld: bool = False) -> Mesh:
        """The mesh of the whole grid; ``full`` re-meshes every block (no cache), ``weld``
        merges the vertices shared by neighbouring blocks (see :func:`to_mesh`)."""
        dev = grid.device
        n = len(grid)
        if full or self._pieces is None:
            remesh = torch.arange(n, device=dev)
            parts = []
        else:
            remesh = self._affected(grid, self._changed(grid))
            stale = torch.zeros(grid.capacity, dtype=torch.bool, device=dev)
            stale[remesh] = True
            old = self._pieces
            parts = [old.keep(~stale[old.vertex_slot], ~stale[old.triangle_slot])] if len(remesh) else [old]
        for start in range(0, len(remesh), self.chunk_blocks):
            parts.append(mesh_blocks(grid, remesh[start:start + self.chunk_blocks], self.min_weight))
        self._pieces = MeshPieces.cat(parts) if parts else MeshPieces.empty(dev)
        grid.pending[remesh] = 0.0
        if self.threshold > 1e-6:
            if self._snapshot is None or len(self._snapshot) < grid.capacity:
                grown = torch.ones_like(grid.tsdf, dtype=torch.float16)
                if self._snapshot is not None:
                    grown[: len(self._snapshot)] = self._snapshot
                self._snapshot = grown
            self._snapshot[remesh] = grid.tsdf[remesh].to(torch.float16)
        self.last_remeshed = int(len(remesh))
        return to_mesh(self._pieces, weld)

    def _changed(self, grid: BlockGrid) -> torch.Tensor:
        """Blocks to re-mesh: newly observed voxels, or TSDF moved past the tolerance since
        the block was last meshed (exact mode: any update)."""
        updated = torch.nonzero(grid.pending[: len(grid)] > 1e-6, as_tuple=True)[0]
        if self.threshold <= 1e-6 or self._snapshot is None or len(updated) == 0:
            return updated
        fresh = torch.isinf(grid.pending[updated])
        moved = updated[~fresh]
        drift = (grid.tsdf[moved] - self._snapshot[moved].float()).abs().amax(dim=(1, 2, 3))
        return torch.cat([updated[fresh], moved[drift > self.threshold]])

    @staticmethod
    def _affected(grid: BlockGrid, changed: torch.Tensor) -> torch.Tensor:
        """Changed blocks plus their allocated - neighbours (whose cubes reach into them)."""
        if len(changed) == 0:
            return changed
        corners = _tables(grid.device)[2]
        around = (grid.coords[changed][:, None, :] - corners[None]).reshape(-1, 3)
        slots = grid.find(around)
        return torch.unique(slots[slots >= 0])
