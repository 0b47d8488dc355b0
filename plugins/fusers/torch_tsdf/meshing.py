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
from contextlib import AbstractContextManager, nullcontext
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
    """(M, B+1, B+1, B+1, ...) values of ``src`` (capacity, B, B, B, ...) for the blocks of
    ``neighbours[:, 0]`` plus one layer from their + neighbours (``fill`` where absent)."""
    B = src.shape[1]
    present = neighbours >= 0
    nb = neighbours.clamp(min=0)
    out = torch.full((len(nb), B + 1, B + 1, B + 1) + tuple(src.shape[4:]), fill, dtype=src.dtype,
                     device=src.device)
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

    def by_block(self) -> "MeshPieces":
        """The pieces ordered by owning block (stable: each block keeps its own order)."""
        vo = torch.sort(self.vertex_slot, stable=True).indices
        new_index = torch.empty_like(vo)
        new_index[vo] = torch.arange(len(vo), device=vo.device)
        to = torch.sort(self.triangle_slot, stable=True).indices
        return MeshPieces(self.positions[vo], self.colors[vo], self.keys[vo], self.vertex_slot[vo],
                          new_index[self.triangles[to]], self.triangle_slot[to])

    @staticmethod
    def cat(parts: list["MeshPieces"]) -> "MeshPieces":
        offset, tris = 0, []
        for part in parts:
            tris.append(part.triangles + offset)
            offset += len(part.positions)
        return MeshPieces(*(torch.cat([getattr(p, f) for p in parts]) for f in
                            ("positions", "colors", "keys", "vertex_slot")),
                          torch.cat(tris), torch.cat([p.triangle_slot for p in parts]))


@dataclass
class BlockPatch:
    """A copy of what marching cubes reads for some blocks: their voxels plus one layer from
    their + neighbours (so it can be meshed while the grid changes).

    Attributes:
        slots (M,) int64 the blocks' slots, origin (M, 3) int64 global index of each block's
        first voxel, tsdf and weight (M, B+1, B+1, B+1) float32, color (M, B+1, B+1, B+1, 3)
        float32, voxel_size metres.
    """

    slots: torch.Tensor
    origin: torch.Tensor
    tsdf: torch.Tensor
    weight: torch.Tensor
    color: torch.Tensor
    voxel_size: float


def gather_blocks(grid: BlockGrid, slots: torch.Tensor) -> BlockPatch:
    """The :class:`BlockPatch` of ``slots`` (M,): a copy, independent of later grid changes."""
    neighbours = _neighbours(grid, slots)
    return BlockPatch(slots.clone(), grid.coords[slots] * grid.block_resolution,
                      _padded(grid.tsdf, neighbours, 1.0), _padded(grid.weight, neighbours, 0.0),
                      _padded(grid.color, neighbours, 0.0), grid.voxel_size)


def mesh_blocks(grid: BlockGrid, slots: torch.Tensor, min_weight: float = 0.0) -> MeshPieces:
    """Marching cubes of the cubes of ``slots`` (M,)."""
    return march(gather_blocks(grid, slots), min_weight)


def march(patch: BlockPatch, min_weight: float = 0.0) -> MeshPieces:
    """Marching cubes of the cubes of the blocks in ``patch`` (reads nothing else)."""
    dev = patch.tsdf.device
    table, counts, corners, edges, edge_axis = _tables(dev)
    B = patch.tsdf.shape[1] - 1
    tsdf, weight = patch.tsdf, patch.weight
    inside = tsdf < 0
    M = len(patch.slots)
    pattern = torch.zeros((M, B, B, B), dtype=torch.int16, device=dev)
    low_weight = torch.full((M, B, B, B), float("inf"), device=dev)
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
    at0 = block * P ** 3 + lin
    flat = tsdf.view(-1)
    v0, v1 = flat[at0], flat[at0 + step]
    denom = v0 - v1
    ok = denom.abs() > 1e-12
    t = torch.where(ok, v0 / torch.where(ok, denom, torch.ones_like(denom)), torch.full_like(v0, 0.5)).clamp_(0, 1)
    colors = patch.color.view(-1, 3)
    c0, c1 = colors[at0], colors[at0 + step]
    p0 = torch.stack([lin // (P * P), (lin // P) % P, lin % P], 1)
    voxel = patch.origin[block] + p0                                           # (V, 3) global index
    pos = voxel.to(torch.float32)
    pos[torch.arange(len(pos), device=dev), axis] += t
    triangles = inverse.reshape(-1, 3)
    # a cube corner exactly on the surface can collapse a triangle to a line or a point
    proper = (triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2]) \
        & (triangles[:, 0] != triangles[:, 2])
    slots = patch.slots
    return MeshPieces(pos * patch.voxel_size, c0 + t[:, None] * (c1 - c0), edge_keys(voxel, axis), slots[block],
                      triangles[proper], slots[m[cube].reshape(-1, 3)[:, 0]][proper])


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
    """Per-block mesh cache; :meth:`extract` re-meshes only what changed, and keeps the pieces
    in block order (a stable sort by block of the kept and new pieces), so that with
    ``tolerance`` 0 an incremental extraction gives exactly the arrays of a full one."""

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

    def extract(self, grid: BlockGrid, full: bool = False, weld: bool = False,
                lock: AbstractContextManager | None = None) -> Mesh:
        """The mesh of the whole grid; ``full`` re-meshes every block (no cache), ``weld``
        merges the vertices shared by neighbouring blocks (see :func:`to_mesh`).

        ``lock`` (held by whoever changes the grid) is taken only to read the grid: to choose
        the blocks, then to copy each chunk of them (:func:`gather_blocks`); the marching cubes
        run outside it, so another thread may integrate meanwhile. A block changed after the
        blocks were chosen keeps its ``pending`` mark and is re-meshed, with its neighbours, by
        the next extraction."""
        lock = lock if lock is not None else nullcontext()
        with lock:
            dev = grid.device
            fresh = full or self._pieces is None
            remesh = torch.arange(len(grid), device=dev) if fresh else self._affected(grid, self._changed(grid))
            seen = grid.pending[remesh].clone()   # a block updated after this keeps its mark (below)
            capacity = grid.capacity
        if fresh:
            parts = []
        elif len(remesh):
            old = self._pieces
            stale = torch.zeros(capacity, dtype=torch.bool, device=dev)
            stale[remesh] = True
            parts = [old.keep(~stale[old.vertex_slot], ~stale[old.triangle_slot])]
        else:
            parts = [self._pieces]
        for start in range(0, len(remesh), self.chunk_blocks):
            chunk = remesh[start:start + self.chunk_blocks]
            with lock:
                patch = gather_blocks(grid, chunk)
                self._meshed(grid, chunk, seen[start:start + self.chunk_blocks])
            parts.append(march(patch, self.min_weight))
        self._pieces = MeshPieces.cat(parts) if parts else MeshPieces.empty(dev)
        if not fresh and len(remesh):   # kept and new pieces merged in block order: the mesh
            self._pieces = self._pieces.by_block()   # is then the one a full extraction makes
        self.last_remeshed = int(len(remesh))
        return to_mesh(self._pieces, weld)

    def _meshed(self, grid: BlockGrid, slots: torch.Tensor, seen: torch.Tensor) -> None:
        """Mark ``slots`` as meshed at the values just copied, except those updated since the
        blocks were chosen (their ``pending`` is no longer ``seen``): their neighbours, chosen
        or copied before that update, must be re-meshed with them next time."""
        now = grid.pending[slots]
        grid.pending[slots] = torch.where(now != seen, now, torch.zeros_like(now))
        if self.threshold > 1e-6:
            if self._snapshot is None or len(self._snapshot) < grid.capacity:
                grown = torch.ones_like(grid.tsdf, dtype=torch.float16)
                if self._snapshot is not None:
                    grown[: len(self._snapshot)] = self._snapshot
                self._snapshot = grown
            self._snapshot[slots] = grid.tsdf[slots].to(torch.float16)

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
