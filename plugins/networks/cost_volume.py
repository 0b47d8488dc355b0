"""Cost volumes of SimpleRecon and SPA-MVSNet.

Hypotheses are per-pixel depth surfaces ``hyp_bdhw`` (B, D, h, w), so one warping code
serves both: SimpleRecon's fronto-parallel planes (the same depth at every pixel, log-spaced
between ``min_depth`` and ``max_depth``) and SPA-MVSNet's prior-guided surfaces
``D̂(u) + k·λ`` for ``k = -n_below .. D - 1 - n_below`` (paper eq. 4: λ = 0.04 m,
n_1 = 31, n_2 = 32 for 64 surfaces).

For every source and hypothesis the reference pixel is lifted to 3D, moved into the source
and projected; the source's matching features are sampled there. Per (source, hypothesis,
pixel) the volume computes SimpleRecon-style metadata (``metadata="full"``): the feature dot
product, validity, the depth of the point in the source relative to the hypothesis depth,
the cosine of the angle between the two viewing rays and the pose-distance terms of the
pair. These are pooled over the valid sources (mean, and the max of the dot product) before
a small MLP reduces them, with the hypothesis' log depth, to one matching score: the result
is (B, D, h, w). Pooling before the MLP (SimpleRecon pools after it) runs the MLP once per
hypothesis instead of once per source and hypothesis, which is what keeps 7 sources within
the CPU budget. ``metadata="dot"`` keeps only the mean dot product (SimpleRecon's fast variant).

Beyond the paper, ``zncc=True`` adds a tenth metadata channel that needs no training to be
invariant to exposure, white balance and camera response: the zero-mean normalised cross
correlation of the reference's gray image with each source's, warped by the hypothesis, over
3x3 windows of the volume's resolution (each a 12x12 box-filtered patch of the input), averaged
over the valid sources (issue on learned depth, "matching that is invariant without data").
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from smapkit.core.geometry import backproject_torch
from smapkit_plugins.networks.blocks import unit_channels

METADATA_CHANNELS = {"full": 9, "dot": 1}
ZNCC_EPS = 1e-5   # variance floor (intensities in [0, 1]): flat patches correlate to about 0


def window_stats(x_bchw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and variance over 3x3 windows (edge-replicated), same shape as ``x_bchw``."""
    padded = F.pad(x_bchw, (1, 1, 1, 1), mode="replicate")
    mean = F.avg_pool2d(padded, 3, 1)
    return mean, (F.avg_pool2d(padded * padded, 3, 1) - mean * mean).clamp(min=0.0)


def zncc(ref_b1hw: torch.Tensor, warped_bdhw: torch.Tensor,
         ref_stats: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """3x3-window ZNCC of a reference gray image (B, 1, h, w) with a source sampled at every
    hypothesis (B, D, h, w); in [-1, 1], (B, D, h, w). ``ref_stats``: the reference's
    :func:`window_stats`, when already computed (one reference, several sources)."""
    ref_mean, ref_var = ref_stats if ref_stats is not None else window_stats(ref_b1hw)
    mean, var = window_stats(warped_bdhw)
    padded = F.pad(ref_b1hw * warped_bdhw, (1, 1, 1, 1), mode="replicate")
    cov = F.avg_pool2d(padded, 3, 1) - ref_mean * mean
    return cov * torch.rsqrt((ref_var + ZNCC_EPS) * (var + ZNCC_EPS))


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

    A reference pixel ``p`` at depth ``d`` lands at ``K (R K_ref^-1 p d + t)`` in the source, so
    the per-pixel term ``K R K_ref^-1 p`` is computed once and every hypothesis costs one
    multiply-add per coordinate.

    Returns:
        feats_bcdhw: (B, C, D, h, w) sampled features (0 outside the image; not masked by
            ``valid``, callers mask what they compute from them),
        valid_bdhw: (B, D, h, w) bool, inside the source image and in front of both cameras,
        src_depth_bdhw: (B, D, h, w) depth of the hypothesis point in the source camera,
        rays_b3n: (B, 3, h*w) the reference rays ``K_ref^-1 p`` (z = 1),
        uv_b2dn: (B, 2, D, h*w) the hypotheses' pixel coordinates in the source.
    """
    b, c, h, w = src_feat_bchw.shape
    d = hyp_bdhw.shape[1]
    rays = backproject_torch(torch.ones_like(hyp_bdhw[:, :1]), invK_ref_b44)[:, :3]  # (B, 3, h*w)
    KR = K_src_b44[:, :3, :3] @ src_T_ref_b44[:, :3, :3]
    Kt = K_src_b44[:, :3, :3] @ src_T_ref_b44[:, :3, 3:]                              # (B, 3, 1)
    per_pixel = (KR @ rays).unsqueeze(2)                                              # (B, 3, 1, h*w)
    cam = per_pixel * hyp_bdhw.reshape(b, 1, d, h * w) + Kt.unsqueeze(-1)             # (B, 3, D, h*w)
    z = cam[:, 2]
    inv_z = 1.0 / z.clamp(min=1e-6)
    u, v = cam[:, 0] * inv_z, cam[:, 1] * inv_z
    grid = torch.stack([(u + 0.5) * (2.0 / w) - 1, (v + 0.5) * (2.0 / h) - 1], dim=-1)  # (B, D, h*w, 2)
    feats = F.grid_sample(src_feat_bchw, grid.view(b, d * h, w, 2), mode="bilinear",
                          padding_mode="zeros", align_corners=False).view(b, c, d, h, w)
    valid = (z > min_depth) & (grid.abs() <= 1).all(-1) & (hyp_bdhw.reshape(b, d, h * w) > min_depth)
    return feats, valid.view(b, d, h, w), z.view(b, d, h, w), rays, torch.stack([u, v], 1)


def channel_dot(feats_bcdhw: torch.Tensor, ref_bchw: torch.Tensor) -> torch.Tensor:
    """Dot product over channels of sampled source features (B, C, D, h, w) with the
    reference's (B, C, h, w): (B, D, h, w).

    Without autograd a loop over channels, which never holds a (B, C, D, h, w) temporary. With
    it one product and a sum: the loop's backward would zero-fill and add a full-size gradient
    for every channel it selects (C of them per source; on the CPU that was a third of a
    training step).
    """
    if torch.is_grad_enabled() and (feats_bcdhw.requires_grad or ref_bchw.requires_grad):
        return (feats_bcdhw * ref_bchw.unsqueeze(2)).sum(1)
    dot = feats_bcdhw[:, 0] * ref_bchw[:, :1]
    for c in range(1, feats_bcdhw.shape[1]):
        dot = dot + feats_bcdhw[:, c] * ref_bchw[:, c:c + 1]
    return dot


class CostVolume(nn.Module):
    """Matching features of a reference and S sources -> a (B, D, h, w) cost volume.

    Args:
        metadata: ``"full"`` (SimpleRecon-style metadata through an MLP) or ``"dot"``.
        mlp_channels: hidden widths of the metadata MLP.
        with_share: ``"dot"`` only: also return the share of sources that see each hypothesis,
            (B, 2D, h, w) (the fine stage's input).
    """

    def __init__(self, metadata: str = "full", mlp_channels: tuple = (16, 16), with_share: bool = False,
                 zncc: bool = False) -> None:
        super().__init__()
        if with_share and metadata != "dot":
            raise ValueError("cost volume: with_share needs metadata='dot'")
        if zncc and metadata != "full":
            raise ValueError("cost volume: zncc needs metadata='full'")
        self.with_share = with_share
        self.zncc = zncc
        if metadata not in METADATA_CHANNELS:
            raise ValueError(f"cost volume metadata must be one of {sorted(METADATA_CHANNELS)}, not {metadata!r}")
        self.metadata = metadata
        self.log_depth_centre = math.log(1.2)
        if metadata == "full":
            layers: list[nn.Module] = []
            c = METADATA_CHANNELS[metadata] + int(zncc)
            for width in mlp_channels:
                layers += [nn.Linear(c, width), nn.LeakyReLU(0.2, inplace=True)]
                c = width
            layers.append(nn.Linear(c, 1))
            self.mlp = nn.Sequential(*layers)

    def forward(self, ref_feat_bchw: torch.Tensor, src_feats_bschw: torch.Tensor, hyp_bdhw: torch.Tensor,
                K_b44: torch.Tensor, invK_b44: torch.Tensor, src_T_ref_bs44: torch.Tensor,
                gray_bv1hw: torch.Tensor | None = None) -> torch.Tensor:
        """All features (B, C, h, w) at the same scale with intrinsics ``K_b44`` of that scale;
        ``src_T_ref_bs44`` (B, S, 4, 4); ``gray_bv1hw`` the views' gray images at that scale
        (view 0 the reference; needed with ``zncc``). Returns (B, D, h, w)."""
        if self.zncc and gray_bv1hw is None:
            raise ValueError("cost volume: zncc needs the views' gray images")
        b, s = src_feats_bschw.shape[:2]
        d, h, w = hyp_bdhw.shape[1:]
        ref_unit = unit_channels(ref_feat_bchw)
        src_unit = unit_channels(src_feats_bschw.flatten(0, 1)).view_as(src_feats_bschw)
        ref_T_src = torch.linalg.inv(src_T_ref_bs44)
        full = self.metadata == "full"
        zeros = hyp_bdhw.new_zeros(b, d, h, w)
        count, sum_dot = zeros.clone(), zeros.clone()
        if full:
            sum_rel, sum_cos, max_dot = zeros.clone(), zeros.clone(), torch.full_like(zeros, -1.0)
            sum_pose = hyp_bdhw.new_zeros(b, 3, d, h, w)
            safe_hyp = hyp_bdhw.clamp(min=1e-3)
            sum_zncc = zeros.clone() if self.zncc else None
            ref_gray_stats = window_stats(gray_bv1hw[:, 0]) if self.zncc else None
        channels = ref_unit.shape[1]
        for i in range(s):
            sampled = torch.cat([src_unit[:, i], gray_bv1hw[:, i + 1]], 1) if self.zncc else src_unit[:, i]
            feats, valid, z_src, rays, _ = warp_source(sampled, hyp_bdhw, invK_b44, K_b44, src_T_ref_bs44[:, i])
            dot = channel_dot(feats[:, :channels] if self.zncc else feats, ref_unit)   # zncc: not the gray channel
            validf = valid.to(dot.dtype)
            count = count + validf
            sum_dot = sum_dot + dot * validf
            if full:
                max_dot = torch.maximum(max_dot, torch.where(valid, dot, torch.full_like(dot, -1.0)))
                sum_rel = sum_rel + torch.log(z_src.clamp(min=1e-3) / safe_hyp) * validf
                sum_cos = sum_cos + ray_cosine(rays, hyp_bdhw, ref_T_src[:, i, :3, 3]) * validf
                sum_pose = sum_pose + pose_terms(ref_T_src[:, i]).view(b, 3, 1, 1, 1) * validf.unsqueeze(1)
                if self.zncc:                                   # the gray image rode along as the last channel
                    sum_zncc = sum_zncc + zncc(gray_bv1hw[:, 0], feats[:, channels], ref_gray_stats) * validf
        norm = 1.0 / count.clamp(min=1.0)
        if not full:
            return torch.cat([sum_dot * norm, count / s], 1) if self.with_share else sum_dot * norm
        seen = count > 0
        pose = sum_pose * norm.unsqueeze(1)
        metadata = [sum_dot * norm, torch.where(seen, max_dot, zeros), count / s, sum_rel * norm, sum_cos * norm,
                    torch.log(safe_hyp) - self.log_depth_centre, pose[:, 0], pose[:, 1], pose[:, 2]]
        if self.zncc:                                                                   # appended last: channel 10
            metadata.append(sum_zncc * norm)
        return self.score(metadata)

    def score(self, metadata: list[torch.Tensor]) -> torch.Tensor:
        """The metadata MLP per hypothesis on the metadata channels, each (B, D, h, w): (B, D, h, w).
        With autograd it runs as 1x1 convolutions on the channels stacked first (the same
        weights; a backward that never moves channels: half of a training step's MLP time on
        the CPU), without it as the linear layers on the channels stacked last (in inference the
        convolutions were about 30 ms a keyframe slower on the CPU: they change memory layout)."""
        if not (torch.is_grad_enabled() and any(m.requires_grad for m in metadata)):
            return self.mlp(torch.stack(metadata, -1)).squeeze(-1)
        b, d, h, w = metadata[0].shape
        x = torch.stack(metadata, 1).view(b, len(metadata), d * h, w)
        for layer in self.mlp:
            if isinstance(layer, nn.Linear):
                x = F.conv2d(x, layer.weight[:, :, None, None], layer.bias)
            else:
                x = layer(x)
        return x.view(b, d, h, w)


def ray_cosine(rays_b3n: torch.Tensor, hyp_bdhw: torch.Tensor, centre_b3: torch.Tensor) -> torch.Tensor:
    """Cosine between the reference ray ``r`` (the point ``r z``) and the ray from the source
    centre ``c`` to that point, ``(|r|^2 z - r.c) / (|r| |r z - c|)``, (B, D, h, w)."""
    b, d, h, w = hyp_bdhw.shape
    r2 = (rays_b3n * rays_b3n).sum(1).view(b, 1, h, w)
    rc = (rays_b3n * centre_b3.unsqueeze(-1)).sum(1).view(b, 1, h, w)
    c2 = (centre_b3 * centre_b3).sum(1).view(b, 1, 1, 1)
    z = hyp_bdhw
    return (r2 * z - rc) * torch.rsqrt((r2 * (r2 * z * z - 2 * rc * z + c2)).clamp(min=1e-12))
