"""Cost volumes of SimpleRecon and SPA-MVSNet.

Hypotheses are per-pixel depth surfaces ``hyp_bdhw`` (B, D, h, w), so one warping code
serves both: SimpleRecon's fronto-parallel planes (the same depth at every pixel, log-spaced
between ``min_depth`` and ``max_depth``) and SPA-MVSNet's prior-guided surfaces
``D̂(u) + k·λ`` for ``k = -n_below .. D - 1 - n_below`` (paper eq. 4: λ = 0.04 m,
n_1 = 31, n_2 = 32 for 64 surfaces).

For every source and hypothesis the reference pixel is lifted to 3D, moved into the source
and projected; the source's matching features are sampled there. Per (source, hypothesis,
pixel) the volume holds SimpleRecon-style metadata (``metadata="full"``): the feature dot
product, validity, the depth of the point in the source relative to the hypothesis depth,
the cosine of the angle between the two viewing rays, the normalised hypothesis depth and
the pose-distance terms of the pair. A small MLP reduces these to one matching score, which
is averaged over the valid sources: the result is (B, D, h, w). ``metadata="dot"`` keeps
only the dot product (SimpleRecon's fast variant).
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from smapkit.geometry import backproject_torch, project_torch

METADATA_CHANNELS = {"full": 9, "dot": 1}


def fronto_parallel_hypotheses(num: int, min_depth: float, max_depth: float, b: int, h: int, w: int,
                               device=None, dtype=torch.float32) -> torch.Tensor:
    """Log-spaced planes, (B, num, h, w) metres."""
    d = torch.exp(torch.linspace(math.log(min_depth), math.log(max_depth), num, device=device, dtype=dtype))
    return d.view(1, num, 1, 1).expand(b, num, h, w).contiguous()


def prior_guided_hypotheses(prior_b1hw: torch.Tensor, num: int, interval: float,
                            n_below: int | None = None) -> torch.Tensor:
    """Surfaces ``prior + k * interval`` for ``k = -n_below .. num - 1 - n_below``, (B, num, h, w).

    ``n_below`` defaults to ``num // 2 - 1`` (31 of 64, the paper's n_1). Values may be <= 0
    where the prior is small; :func:`warp_source` marks such hypotheses invalid.
    """
    n_below = num // 2 - 1 if n_below is None else n_below
    k = torch.arange(num, device=prior_b1hw.device, dtype=prior_b1hw.dtype) - n_below
    return prior_b1hw + interval * k.view(1, num, 1, 1)


def pose_terms(ref_T_src_b44: torch.Tensor) -> torch.Tensor:
    """DeepVideoMVS pose-distance terms (t, R, combined) of each pair, (B, 3)."""
    t = ref_T_src_b44[:, :3, 3].norm(dim=1)
    trace = ref_T_src_b44[:, 0, 0] + ref_T_src_b44[:, 1, 1] + ref_T_src_b44[:, 2, 2]
    r = torch.sqrt((2.0 * (1.0 - trace.clamp(max=3.0) / 3.0)).clamp(min=0.0))
    return torch.stack([t, r, torch.sqrt(t * t + r * r)], dim=1)


def warp_source(src_feat_bchw: torch.Tensor, hyp_bdhw: torch.Tensor, invK_ref_b44: torch.Tensor,
                K_src_b44: torch.Tensor, src_T_ref_b44: torch.Tensor, min_depth: float = 1e-3):
    """Sample source features at the projections of every hypothesis.

    Returns:
        feats_bcdhw: (B, C, D, h, w) sampled features (0 where invalid),
        valid_bdhw: (B, D, h, w) bool, inside the source image and in front of both cameras,
        src_depth_bdhw: (B, D, h, w) depth of the hypothesis point in the source camera,
        points_ref_b3dn: (B, 3, D, h*w) the hypothesis points in the reference camera,
        uv_b2dn: (B, 2, D, h*w) their pixel coordinates in the source.
    """
    b, c, h, w = src_feat_bchw.shape
    d = hyp_bdhw.shape[1]
    rays = backproject_torch(torch.ones_like(hyp_bdhw[:, :1]), invK_ref_b44)[:, :3]  # (B, 3, h*w)
    points = rays.unsqueeze(2) * hyp_bdhw.reshape(b, 1, d, h * w)                     # (B, 3, D, h*w)
    homo = torch.cat([points, torch.ones_like(points[:, :1])], 1).reshape(b, 4, d * h * w)
    uv, z = project_torch(src_T_ref_b44 @ homo, K_src_b44)
    grid = torch.stack([(uv[:, 0] + 0.5) / w * 2 - 1, (uv[:, 1] + 0.5) / h * 2 - 1], dim=-1)
    feats = F.grid_sample(src_feat_bchw, grid.view(b, d * h, w, 2), mode="bilinear",
                          padding_mode="zeros", align_corners=False).view(b, c, d, h, w)
    valid = ((z[:, 0] > min_depth) & (grid.abs() <= 1).all(-1)).view(b, d, h, w)
    valid &= hyp_bdhw > min_depth
    return (feats * valid.unsqueeze(1), valid, z.view(b, d, h, w), points,
            uv.view(b, 2, d, h * w))


class CostVolume(nn.Module):
    """Matching features of a reference and S sources -> a (B, D, h, w) cost volume.

    Args:
        metadata: ``"full"`` (SimpleRecon-style metadata through an MLP) or ``"dot"``.
        mlp_channels: hidden widths of the metadata MLP.
    """

    def __init__(self, metadata: str = "full", mlp_channels: tuple = (16, 16)) -> None:
        super().__init__()
        if metadata not in METADATA_CHANNELS:
            raise ValueError(f"cost volume metadata must be one of {sorted(METADATA_CHANNELS)}, not {metadata!r}")
        self.metadata = metadata
        self.log_depth_centre = math.log(1.2)
        if metadata == "full":
            layers: list[nn.Module] = []
            c = METADATA_CHANNELS[metadata]
            for width in mlp_channels:
                layers += [nn.Conv2d(c, width, 1), nn.LeakyReLU(0.2, inplace=True)]
                c = width
            layers.append(nn.Conv2d(c, 1, 1))
            self.mlp = nn.Sequential(*layers)

    def forward(self, ref_feat_bchw: torch.Tensor, src_feats_bschw: torch.Tensor, hyp_bdhw: torch.Tensor,
                K_b44: torch.Tensor, invK_b44: torch.Tensor, src_T_ref_bs44: torch.Tensor) -> torch.Tensor:
        """All features (B, C, h, w) at the same scale with intrinsics ``K_b44`` of that scale;
        ``src_T_ref_bs44`` (B, S, 4, 4). Returns (B, D, h, w)."""
        b, s = src_feats_bschw.shape[:2]
        c, h, w = ref_feat_bchw.shape[1:]
        d = hyp_bdhw.shape[1]
        ref_unit = F.normalize(ref_feat_bchw, dim=1).unsqueeze(2)                      # (B, C, 1, h, w)
        total = hyp_bdhw.new_zeros(b, d, h, w)
        count = hyp_bdhw.new_zeros(b, d, h, w)
        for i in range(s):
            src_T_ref = src_T_ref_bs44[:, i]
            feats, valid, z_src, points, _ = warp_source(F.normalize(src_feats_bschw[:, i], dim=1), hyp_bdhw,
                                                         invK_b44, K_b44, src_T_ref)
            dot = (feats * ref_unit).sum(1)                                              # (B, D, h, w)
            validf = valid.to(dot.dtype)
            if self.metadata == "dot":
                score = dot
            else:
                score = self.mlp(self._metadata(dot, validf, z_src, points, hyp_bdhw, src_T_ref)
                                 .view(b, -1, d * h, w)).view(b, d, h, w)
            total = total + score * validf
            count = count + validf
        return total / count.clamp(min=1.0)

    def _metadata(self, dot, validf, z_src, points_b3dn, hyp_bdhw, src_T_ref_b44) -> torch.Tensor:
        """(B, 9, D, h, w): dot, validity, log source/hypothesis depth, ray-angle cosine,
        normalised log depth, the three pose terms, and the validity-weighted dot."""
        b, d, h, w = hyp_bdhw.shape
        ref_T_src = torch.linalg.inv(src_T_ref_b44)
        centre_src = ref_T_src[:, :3, 3].view(b, 3, 1, 1)                               # in the ref frame
        ray_ref = F.normalize(points_b3dn, dim=1)
        ray_src = F.normalize(points_b3dn - centre_src, dim=1)
        cos = (ray_ref * ray_src).sum(1).view(b, d, h, w)
        safe_hyp = hyp_bdhw.clamp(min=1e-3)
        rel_depth = torch.log(z_src.clamp(min=1e-3) / safe_hyp) * validf
        log_depth = torch.log(safe_hyp) - self.log_depth_centre
        terms = pose_terms(ref_T_src).view(b, 3, 1, 1, 1).expand(b, 3, d, h, w)
        return torch.cat([torch.stack([dot, validf, rel_depth, cos * validf, log_depth, dot * validf], 1),
                          terms], 1)
