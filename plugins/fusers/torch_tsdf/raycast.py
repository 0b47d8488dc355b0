"""Ray casting depth (and normals) from the TSDF volume.

Each pixel's ray is marched in z-depth from ``depth_min`` to ``depth_max``. Steps: half a
truncation through unallocated space, one voxel through allocated but unobserved voxels,
and inside the truncation band a step proportional to the TSDF (never below half a voxel).
A hit is a change from positive to negative TSDF between two observed samples, refined by
linear interpolation; a ray that enters negative TSDF from unobserved space stops without a
hit (it is looking at a surface from behind). Samples are trilinear over the 8 voxel
centres around the point, all of which must be observed.
"""
from __future__ import annotations

import torch

from smapkit_plugins.fusers.torch_tsdf.hashing import BlockGrid


def sample_tsdf(grid: BlockGrid, points: torch.Tensor, min_weight: float = 0.0,
                with_color: bool = False):
    """Trilinear TSDF at (N, 3) world points.

    Returns:
        tsdf (N,) in truncation units, observed (N,) bool (all 8 neighbours have weight above
        ``min_weight``), allocated (N,) bool (the point's own block exists), and with
        ``with_color`` the (N, 3) colour.
    """
    B = grid.block_resolution
    g = points / grid.voxel_size
    base = torch.floor(g)
    frac = g - base
    base = base.to(torch.int64)
    dev = points.device
    offs = torch.tensor([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], device=dev)
    vox = base[:, None, :] + offs[None]                                          # (N, 8, 3)
    block = torch.div(vox, B, rounding_mode="floor")
    local = vox - block * B
    # most points have all 8 neighbours in their own block: one lookup, 8 only at block faces
    own_block = block[:, 0]
    slot = grid.find(own_block)[:, None].repeat(1, 8)
    face = (local[:, 0] == B - 1).any(1)
    if bool(face.any()):
        slot[face] = grid.find(block[face].reshape(-1, 3)).reshape(-1, 8)
    present = slot >= 0
    s = slot.clamp(min=0)
    lx, ly, lz = local[..., 0], local[..., 1], local[..., 2]
    w = torch.where(present, grid.weight[s, lx, ly, lz], torch.zeros((), device=dev))
    val = grid.tsdf[s, lx, ly, lz]
    fo = offs.to(frac.dtype)
    tri = torch.prod(torch.where(fo[None].bool(), frac[:, None, :], 1 - frac[:, None, :]), dim=2)  # (N, 8)
    tsdf = (val * tri).sum(1)
    observed = (w > min_weight).all(1)
    own = slot[:, 0] >= 0
    if with_color:
        return tsdf, observed, own, (grid.color[s, lx, ly, lz] * tri[..., None]).sum(1)
    return tsdf, observed, own


def raycast(grid: BlockGrid, K: torch.Tensor, world_T_cam: torch.Tensor, height: int, width: int,
            truncation: float, depth_min: float, depth_max: float, min_weight: float = 0.0,
            normals: bool = False, max_steps: int = 2000):
    """(H, W) float32 z-depth (0 = no hit) and, with ``normals``, (H, W, 3) unit world normals
    (towards free space; 0 where no hit) of the fused surface seen from ``world_T_cam``."""
    dev = grid.device
    v, u = torch.meshgrid(torch.arange(height, device=dev, dtype=torch.float32),
                          torch.arange(width, device=dev, dtype=torch.float32), indexing="ij")
    dirs_cam = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1).reshape(-1, 3)
    dirs = dirs_cam @ world_T_cam[:3, :3].T                                       # z-depth 1 per unit
    origin = world_T_cam[:3, 3]
    inv_len = 1.0 / torch.linalg.norm(dirs, dim=1)
    n = dirs.shape[0]
    depth = torch.zeros(n, device=dev)
    if len(grid) == 0:
        out = depth.reshape(height, width)
        return (out, torch.zeros((height, width, 3), device=dev)) if normals else out
    t = torch.full((n,), float(depth_min), device=dev)
    prev_t = t.clone()
    prev_f = torch.full((n,), float("nan"), device=dev)       # nan = previous sample unobserved
    alive = torch.arange(n, device=dev)
    voxel = grid.voxel_size
    for _ in range(max_steps):
        if len(alive) == 0:
            break
        ta = t[alive]
        f, observed, allocated = sample_tsdf(grid, origin + dirs[alive] * ta[:, None], min_weight)
        pf = prev_f[alive]
        hit = observed & (f <= 0) & (pf > 0)
        if bool(hit.any()):
            idx = alive[hit]
            p_t, p_f, c_f = prev_t[idx], pf[hit], f[hit]
            depth[idx] = p_t + (ta[hit] - p_t) * p_f / (p_f - c_f)
        stop = hit | (observed & (f <= 0)) | (ta >= depth_max)
        step = torch.where(observed, torch.clamp(f * truncation * 0.9, min=0.5 * voxel),
                           torch.where(allocated, torch.full_like(f, voxel), torch.full_like(f, 0.5 * truncation)))
        step = step * inv_len[alive]
        prev_t[alive] = ta
        prev_f[alive] = torch.where(observed, f, torch.full_like(f, float("nan")))
        t[alive] = torch.clamp(ta + step, max=depth_max)
        alive = alive[~stop]
    depth = torch.where(depth <= depth_max, depth, torch.zeros_like(depth))
    out = depth.reshape(height, width)
    if not normals:
        return out
    return out, _normals(grid, origin, dirs, depth, voxel, min_weight).reshape(height, width, 3)


def _normals(grid: BlockGrid, origin: torch.Tensor, dirs: torch.Tensor, depth: torch.Tensor, voxel: float,
             min_weight: float) -> torch.Tensor:
    """Unit TSDF gradients (central differences, one voxel apart) at the hits."""
    out = torch.zeros_like(dirs)
    hit = torch.nonzero(depth > 0, as_tuple=True)[0]
    if len(hit) == 0:
        return out
    p = origin + dirs[hit] * depth[hit, None]
    grad = torch.zeros_like(p)
    for axis in range(3):
        step = torch.zeros(3, device=p.device)
        step[axis] = voxel
        ahead = sample_tsdf(grid, p + step, min_weight)[0]
        behind = sample_tsdf(grid, p - step, min_weight)[0]
        grad[:, axis] = ahead - behind
    out[hit] = torch.nn.functional.normalize(grad, dim=1)
    return out
