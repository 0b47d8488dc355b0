"""A growing hash of allocated voxel blocks on torch tensors (any device).

Voxel ``g`` (integer (3,) world index) has its centre at ``g * voxel_size``. Block ``b``
holds the voxels ``b * B + l`` for ``l`` in ``[0, B)^3`` (``B`` = ``block_resolution``, 8 in
the paper). Every allocated block owns a slot; per-voxel attributes live in tensors indexed
``[slot, x, y, z]``.

The hash is a sorted key array searched with ``torch.searchsorted``: lookups and inserts
are vectorised and run unchanged on CPU and CUDA.
"""
from __future__ import annotations

import torch

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
#: blocks further than this (in block units) from the origin are not allocated, so that
#: voxel indices (block * resolution + local, resolution <= 32) fit 20 bits per axis
MAX_BLOCK_COORD = (1 << 14) - 1
#: largest supported block resolution
MAX_BLOCK_RESOLUTION = 32


def encode_blocks(coords: torch.Tensor) -> torch.Tensor:
    """(N, 3) int64 block coordinates -> (N,) int64 keys (order-preserving per axis)."""
    c = coords.to(torch.int64) + _OFFSET
    return (c[:, 0] << (2 * _BITS)) | (c[:, 1] << _BITS) | c[:, 2]


def decode_blocks(keys: torch.Tensor) -> torch.Tensor:
    """(N,) int64 keys -> (N, 3) int64 block coordinates."""
    mask = (1 << _BITS) - 1
    return torch.stack([(keys >> (2 * _BITS)) & mask, (keys >> _BITS) & mask, keys & mask], 1) - _OFFSET


class BlockGrid:
    """Allocated blocks with TSDF, weight and colour per voxel.

    Attributes (``n`` = allocated blocks, ``B`` = block resolution):
        coords: (n, 3) int64 block coordinates by slot.
        tsdf: (capacity, B, B, B) float32 truncated SDF in [-1, 1] (units of the truncation).
        weight: (capacity, B, B, B) float32 accumulated weight (0 = never observed).
        color: (capacity, B, B, B, 3) float32 RGB in [0, 1].
        pending: (capacity,) float32, per block the sum of the largest TSDF change of each
            update since its last meshing (in truncation units; inf when a voxel was observed
            for the first time): how stale the block's mesh may be.
    """

    def __init__(self, voxel_size: float, block_resolution: int = 8, device: str | torch.device = "cpu",
                 capacity: int = 1024) -> None:
        self.voxel_size = float(voxel_size)
        self.block_resolution = B = int(block_resolution)
        if not 1 <= B <= MAX_BLOCK_RESOLUTION:
            raise ValueError(f"block_resolution must be in [1, {MAX_BLOCK_RESOLUTION}], got {B}")
        self.device = torch.device(device)
        self._keys = torch.zeros(0, dtype=torch.int64, device=self.device)   # sorted
        self._key_slots = torch.zeros(0, dtype=torch.int64, device=self.device)
        self.coords = torch.zeros((0, 3), dtype=torch.int64, device=self.device)
        capacity = max(1, int(capacity))
        self.tsdf = torch.ones((capacity, B, B, B), dtype=torch.float32, device=self.device)
        self.weight = torch.zeros((capacity, B, B, B), dtype=torch.float32, device=self.device)
        self.color = torch.zeros((capacity, B, B, B, 3), dtype=torch.float32, device=self.device)
        self.pending = torch.zeros(capacity, dtype=torch.float32, device=self.device)

    @property
    def block_size(self) -> float:
        """Edge of a block in metres."""
        return self.voxel_size * self.block_resolution

    def __len__(self) -> int:
        return int(self.coords.shape[0])

    @property
    def capacity(self) -> int:
        return int(self.tsdf.shape[0])

    def find(self, coords: torch.Tensor) -> torch.Tensor:
        """(N, 3) block coordinates -> (N,) int64 slots, -1 where not allocated."""
        keys = encode_blocks(coords)
        if len(self._keys) == 0 or len(keys) == 0:
            return torch.full((len(keys),), -1, dtype=torch.int64, device=self.device)
        pos = torch.searchsorted(self._keys, keys).clamp_(max=len(self._keys) - 1)
        hit = self._keys[pos] == keys
        return torch.where(hit, self._key_slots[pos], torch.full_like(pos, -1))

    def allocate(self, coords: torch.Tensor) -> torch.Tensor:
        """Slots of the (N, 3) unique block coordinates ``coords``, allocating missing ones."""
        slots = self.find(coords)
        new = slots < 0
        if bool(new.any()):
            fresh = coords[new].to(torch.int64)
            first = len(self)
            self._grow(first + len(fresh))
            new_slots = torch.arange(first, first + len(fresh), dtype=torch.int64, device=self.device)
            self.coords = torch.cat([self.coords, fresh])
            keys = torch.cat([self._keys, encode_blocks(fresh)])
            key_slots = torch.cat([self._key_slots, new_slots])
            order = torch.argsort(keys)
            self._keys, self._key_slots = keys[order], key_slots[order]
            slots[new] = new_slots
        return slots

    def _grow(self, needed: int) -> None:
        if needed <= self.capacity:
            return
        capacity = self.capacity
        while capacity < needed:
            capacity *= 2
        extra = capacity - self.capacity
        B = self.block_resolution
        self.tsdf = torch.cat([self.tsdf, torch.ones((extra, B, B, B), dtype=torch.float32, device=self.device)])
        self.weight = torch.cat([self.weight, torch.zeros((extra, B, B, B), dtype=torch.float32,
                                                          device=self.device)])
        self.color = torch.cat([self.color, torch.zeros((extra, B, B, B, 3), dtype=torch.float32,
                                                        device=self.device)])
        self.pending = torch.cat([self.pending, torch.zeros(extra, dtype=torch.float32, device=self.device)])

    def memory_bytes(self) -> int:
        """Bytes held by the voxel and hash tensors."""
        tensors = (self.tsdf, self.weight, self.color, self.pending, self.coords, self._keys, self._key_slots)
        return int(sum(t.element_size() * t.nelement() for t in tensors))

    def state(self) -> dict[str, torch.Tensor]:
        """The allocated part of the grid, on the CPU (for saving)."""
        n = len(self)
        return {"coords": self.coords.cpu(), "tsdf": self.tsdf[:n].cpu(), "weight": self.weight[:n].cpu(),
                "color": self.color[:n].cpu()}

    def load_state(self, coords: torch.Tensor, tsdf: torch.Tensor, weight: torch.Tensor,
                   color: torch.Tensor) -> None:
        """Replace the grid's content by saved blocks (all pending a mesh)."""
        B = self.block_resolution
        n = int(coords.shape[0])
        if tuple(tsdf.shape) != (n, B, B, B) or tuple(weight.shape) != (n, B, B, B) \
                or tuple(color.shape) != (n, B, B, B, 3):
            raise ValueError(f"saved blocks do not match {n} blocks of {B}^3 voxels")
        self.__init__(self.voxel_size, B, self.device, capacity=max(n, 1))
        slots = self.allocate(coords.to(self.device))
        self.tsdf[slots] = tsdf.to(self.device, torch.float32)
        self.weight[slots] = weight.to(self.device, torch.float32)
        self.color[slots] = color.to(self.device, torch.float32)
        self.pending[slots] = float("inf")
