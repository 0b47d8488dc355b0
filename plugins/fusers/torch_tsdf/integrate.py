"""Projective TSDF integration of one depth map into a :class:`BlockGrid`.

1. Allocation: every valid pixel is swept along its ray over depth ``d +- truncation``; the
   blocks the sweep touches are allocated (deduplicated with a dense bitmap over the
   frame's block bounding box, so no sort).
2. Update: every voxel of those blocks is projected into the depth map (nearest pixel);
   with ``sdf = depth - z``, voxels with ``sdf >= -truncation`` take the observation
   ``min(sdf / truncation, 1)`` into a weighted running average of the TSDF (and of the colour
   where ``sdf < truncation``, near the surface); the
   weight is capped at ``max_weight`` so the map keeps following new observations.

All steps are vectorised torch on the grid's device.
"""
from __future__ import annotations

import math

import torch

from smapkit_plugins.fusers.torch_tsdf.hashing import MAX_BLOCK_COORD, BlockGrid

_MAX_BITMAP_CELLS = 64_000_000


def camera_points(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(H, W) z-depth -> (H, W, 3) points in the camera frame (pixel centres at integers)."""
    h, w = depth.shape
    v, u = torch.meshgrid(torch.arange(h, device=depth.device, dtype=depth.dtype),
                          torch.arange(w, device=depth.device, dtype=depth.dtype), indexing="ij")
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return torch.stack([x * depth, y * depth, depth], -1)


def frustum_blocks(depth: torch.Tensor, valid: torch.Tensor, K: torch.Tensor, world_T_cam: torch.Tensor,
                   truncation: float, block_size: float, stride: int = 1) -> torch.Tensor:
    """(M, 3) int64 unique blocks within ``truncation`` (along the rays) of the valid depth.

    Args:
        depth: (H, W) float32 z-depth in metres; valid: (H, W) bool.
        K: (3, 3) intrinsics; world_T_cam: (4, 4) pose.
        stride: use every ``stride``-th pixel in both directions (1 = all).
    """
    if stride > 1:
        depth, valid = depth[::stride, ::stride], valid[::stride, ::stride]
        K = K.clone()
        K[:2] /= stride
    rows, cols = torch.nonzero(valid, as_tuple=True)
    d = depth[rows, cols]
    rays = torch.stack([(cols.to(d.dtype) - K[0, 2]) / K[0, 0], (rows.to(d.dtype) - K[1, 2]) / K[1, 1],
                        torch.ones_like(d)], -1)                                  # (P, 3), z = 1
    steps = max(2, int(math.ceil(2.0 * truncation / block_size)) + 1)          # spacing <= a block
    offsets = torch.linspace(-truncation, truncation, steps, device=d.device, dtype=d.dtype)
    z = (d[:, None] + offsets[None]).clamp_(min=1e-3)                             # (P, S)
    pts = rays[:, None, :] * z[..., None]                                         # (P, S, 3)
    world = pts.reshape(-1, 3) @ world_T_cam[:3, :3].T + world_T_cam[:3, 3]
    blocks = torch.floor(world / block_size).to(torch.int32)
    inside = (blocks.abs() <= MAX_BLOCK_COORD).all(1)
    blocks = blocks[inside]
    if len(blocks) == 0:
        return blocks.reshape(0, 3).to(torch.int64)
    low = blocks.min(0).values
    extent = blocks.max(0).values - low + 1
    cells = int(extent[0]) * int(extent[1]) * int(extent[2])
    if cells > _MAX_BITMAP_CELLS:
        return torch.unique(blocks, dim=0).to(torch.int64)
    rel = blocks - low
    linear = (rel[:, 0] * extent[1] + rel[:, 1]) * extent[2] + rel[:, 2]
    hit = torch.zeros(cells, dtype=torch.bool, device=d.device)
    hit[linear] = True
    linear = torch.nonzero(hit, as_tuple=True)[0]
    ez = extent[2]
    eyz = extent[1] * ez
    return (torch.stack([linear // eyz, (linear % eyz) // ez, linear % ez], 1) + low).to(torch.int64)


def integrate_depth(grid: BlockGrid, depth: torch.Tensor, valid: torch.Tensor, color: torch.Tensor | None,
                    pixel_weight: torch.Tensor | None, K: torch.Tensor, world_T_cam: torch.Tensor,
                    truncation: float, max_weight: float, alloc_stride: int = 1,
                    chunk_blocks: int = 4096) -> int:
    """Fuse one frame into ``grid``; returns the number of blocks updated.

    Args:
        depth: (H, W) float32 z-depth (metres); valid: (H, W) bool, pixels allowed to fuse.
        color: (H, W, 3) float32 RGB in [0, 1], or None (colour untouched).
        pixel_weight: (H, W) float32 observation weight (e.g. MVS confidence), or None (1).
        K: (3, 3) float32 intrinsics at the depth resolution; world_T_cam: (4, 4) float32.
        max_weight: cap of the accumulated weight (<= 0: no cap).
    """
    blocks = frustum_blocks(depth, valid, K, world_T_cam, truncation, grid.block_size, alloc_stride)
    if len(blocks) == 0:
        return 0
    slots = grid.allocate(blocks)
    B = grid.block_resolution
    dev, dt = depth.device, depth.dtype
    h, w = depth.shape
    cam_T_world = torch.linalg.inv(world_T_cam)
    R, t = cam_T_world[:3, :3], cam_T_world[:3, 3]
    local = torch.stack(torch.meshgrid(*(torch.arange(B, device=dev, dtype=dt),) * 3, indexing="ij"), -1)
    local_cam = (local.reshape(-1, 3) * grid.voxel_size) @ R.T                     # (B^3, 3)
    depth_flat = torch.where(valid, depth, torch.zeros_like(depth)).reshape(-1)
    color_flat = color.reshape(-1, 3) if color is not None else None
    weight_flat = pixel_weight.reshape(-1) if pixel_weight is not None else None
    tsdf_flat, weight_all = grid.tsdf.view(-1), grid.weight.view(-1)
    color_all = grid.color.view(-1, 3)
    per_block = B ** 3
    updated = 0
    for start in range(0, len(slots), chunk_blocks):
        s = slots[start:start + chunk_blocks]
        origin = grid.coords[s].to(dt) * grid.block_size                           # (M, 3)
        p = ((origin @ R.T + t)[:, None, :] + local_cam[None]).reshape(-1, 3)       # (M * B^3, 3)
        z = p[:, 2]
        inv_z = 1.0 / z.clamp(min=1e-6)
        u = torch.round(p[:, 0] * inv_z * K[0, 0] + K[0, 2])
        v = torch.round(p[:, 1] * inv_z * K[1, 1] + K[1, 2])
        seen = (z > 1e-6) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        pix = torch.where(seen, v * w + u, torch.zeros_like(u)).to(torch.int64)
        d = depth_flat[pix]
        sdf = d - z
        use = torch.nonzero(seen & (d > 0) & (sdf >= -truncation), as_tuple=True)[0]
        if len(use) == 0:
            continue
        sdf, pix = sdf[use], pix[use]
        block_of = use // per_block
        voxel = s[block_of] * per_block + (use - block_of * per_block)             # flat voxel index
        obs_w = torch.ones_like(sdf) if weight_flat is None else weight_flat[pix]
        tsdf_obs = torch.clamp(sdf / truncation, max=1.0)
        old_w = weight_all[voxel]
        new_w = old_w + obs_w
        old_t = tsdf_flat[voxel]
        new_t = (old_t * old_w + tsdf_obs * obs_w) / new_w
        tsdf_flat[voxel] = new_t
        change = torch.where(old_w > 0, (new_t - old_t).abs(), torch.full_like(new_t, float("inf")))
        block_change = torch.zeros(len(s), device=dev).scatter_reduce_(0, block_of, change, "amax")
        if color_flat is not None:  # colour only matters near the surface
            near = torch.nonzero(sdf < truncation, as_tuple=True)[0]
            vn = voxel[near]
            wn, on = obs_w[near, None], old_w[near, None]
            color_all[vn] = (color_all[vn] * on + color_flat[pix[near]] * wn) / (on + wn)
        weight_all[voxel] = new_w.clamp_(max=max_weight) if max_weight > 0 else new_w
        grid.pending[s] += block_change
        updated += int((block_change > 0).sum())
    return updated
