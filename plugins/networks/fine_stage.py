"""A fine matching stage after the MVS network's decoder (beyond the paper; off unless a
weights file was trained with it, ``MVSNetConfig.fine_hypotheses > 0``).

Why: the network's cost volume lives at 1/4 of its 256x192 input. On held-out synthetic
sequences one pixel of disparity in the best source is there a median 0.18 m of depth, and the
network's depth error (AbsDiff 0.14 m on held-out tuples) is about that one pixel. At 1/2 the
pixel is half as deep, and hypotheses at a fraction of it let a soft-argmax resolve sub-pixel
matches.

``FineStage`` refines the network's stride-2 depth:

1. matching features at 1/2 for every view: a 3x3 conv-BN-act and a 1x1 projection of the
   matching encoder's first (stride-2) feature map;
2. D hypotheses per pixel, log-spaced around the coarse depth ``d``:
   ``d_k = d * exp(spacing * (k - (D - 1) / 2))``;
3. per hypothesis, the mean over valid sources of the normalised feature dot product and the
   share of valid sources, (B, 2D, h, w);
4. a small CNN over those and the decoder's stride-2 features -> logits over the D
   hypotheses; the depth is ``d * exp(sum_k softmax_k * spacing * (k - (D - 1) / 2))``.

The last layer starts at zero, so an untrained stage returns the coarse depth unchanged.

Variants (``MVSNetConfig``; the default is the first attempt's design):

- ``fine_stride=1`` runs the stage at the full working size (256x192), where one pixel of
  disparity is a quarter of the cost volume's. Its matching features are the stride-2 ones
  upsampled plus a 3x3 convolution of the normalised image; the coarse depth (in log depth)
  and a 1x1 projection of the decoder's features to 8 channels are upsampled bilinearly. The
  output is the full-size depth.
- ``fine_residual`` adds a bounded residual to the expectation:
  ``log d = log c + sum_k p_k o_k + spacing * tanh(r)``, ``r`` an extra output channel, so a
  match between two hypotheses needs no sharp softmax (at most one step either way).
- ``fine_sources`` > 0 matches against only the first that many sources (the window's order),
  which bounds the stage's cost at mapping time's 7 sources.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from smapkit_plugins.networks.blocks import conv_bn_act
from smapkit_plugins.networks.cost_volume import CostVolume


class FineStage(nn.Module):
    """See the module docstring.

    Args:
        stem_channels: channels of the matching encoder's stride-2 map.
        decoder_channels: channels of the decoder's stride-2 features.
        hypotheses: D, hypotheses per pixel.
        spacing: log-depth step between hypotheses (0.02: +-11 % for D = 12).
        channels: matching feature channels.
        width: channels of the refinement CNN.
        full_size: run at the input size (twice the stride-2 maps' size; ``fine_stride=1``).
        residual: add the bounded residual (module docstring).
        sources: match against at most this many sources (0: all).
    """

    def __init__(self, stem_channels: int, decoder_channels: int, hypotheses: int = 12, spacing: float = 0.02,
                 channels: int = 8, width: int = 32, full_size: bool = False, residual: bool = False,
                 sources: int = 0) -> None:
        super().__init__()
        if hypotheses < 2 or spacing <= 0:
            raise ValueError("FineStage: hypotheses must be >= 2 and spacing > 0")
        if sources < 0:
            raise ValueError("FineStage: sources must be >= 0 (0: all)")
        self.hypotheses, self.spacing, self.residual, self.sources = hypotheses, spacing, residual, sources
        self.full_size = full_size
        self.matching = nn.Sequential(conv_bn_act(stem_channels, 16, 3, 1), nn.Conv2d(16, channels, 1))
        context = decoder_channels
        if full_size:   # image detail at full size, and a thin projection of the decoder's features to upsample
            self.pixel = nn.Conv2d(3, channels, 3, 1, 1)
            context = 8
            self.context = nn.Conv2d(decoder_channels, context, 1)
        self.volume = CostVolume("dot", with_share=True)          # no parameters
        self.refine = nn.Sequential(conv_bn_act(2 * hypotheses + context, width, 3, 1),
                                    conv_bn_act(width, width, 3, 1),
                                    nn.Conv2d(width, hypotheses + int(residual), 3, 1, 1))
        nn.init.zeros_(self.refine[-1].weight)
        nn.init.zeros_(self.refine[-1].bias)

    def offsets(self, like: torch.Tensor) -> torch.Tensor:
        """(1, D, 1, 1) log-depth offsets of the hypotheses, centred on 0."""
        k = torch.arange(self.hypotheses, device=like.device, dtype=like.dtype) - (self.hypotheses - 1) / 2
        return (self.spacing * k).view(1, -1, 1, 1)

    def features(self, stem_bvchw: torch.Tensor, images_bv3hw: torch.Tensor | None = None) -> torch.Tensor:
        """(B, V, channels, h, w) matching features at the stage's size: the stem's, plus with
        ``full_size`` the upsampled stem's and the normalised images' (B, V, 3, 2h, 2w)."""
        b, v, c, h, w = stem_bvchw.shape
        feats = self.matching(stem_bvchw.reshape(b * v, c, h, w))
        if self.full_size:
            if images_bv3hw is None:
                raise ValueError("FineStage: full_size needs the normalised images")
            rgb = images_bv3hw.reshape(b * v, *images_bv3hw.shape[2:])
            feats = F.interpolate(feats, size=rgb.shape[-2:], mode="bilinear", align_corners=False) + self.pixel(rgb)
        return feats.view(b, v, *feats.shape[1:])

    def cost(self, stem_bvchw: torch.Tensor, centre_b1hw: torch.Tensor, K_b44: torch.Tensor,
             src_T_ref_bs44: torch.Tensor, images_bv3hw: torch.Tensor | None = None) -> torch.Tensor:
        """Steps 1-3: (B, 2D, h, w), the mean normalised dot product per hypothesis, then the
        share of sources that see it. ``stem_bvchw`` (B, V, C, h, w), view 0 the reference;
        ``centre_b1hw`` metres at the stage's size; ``K_b44`` intrinsics at that size;
        ``src_T_ref_bs44`` (B, V-1, 4, 4); ``images_bv3hw`` see :meth:`features`."""
        if self.sources:
            stem_bvchw, src_T_ref_bs44 = stem_bvchw[:, :1 + self.sources], src_T_ref_bs44[:, :self.sources]
            images_bv3hw = None if images_bv3hw is None else images_bv3hw[:, :1 + self.sources]
        feats = self.features(stem_bvchw, images_bv3hw)
        hyp = centre_b1hw * self.offsets(centre_b1hw).exp()                          # (B, D, h, w)
        return self.volume(feats[:, 0], feats[:, 1:], hyp, K_b44, torch.linalg.inv(K_b44), src_T_ref_bs44)

    def forward(self, stem_bvchw: torch.Tensor, coarse_b1hw: torch.Tensor, decoder_bchw: torch.Tensor,
                K_b44: torch.Tensor, src_T_ref_bs44: torch.Tensor,
                images_bv3hw: torch.Tensor | None = None) -> torch.Tensor:
        """As :meth:`cost`, with ``coarse_b1hw`` the stride-2 depth to refine (not
        differentiated; upsampled in log depth with ``full_size``) and ``decoder_bchw``
        (B, C, h, w) the decoder's stride-2 features; returns (B, 1, H, W) metres at the
        stage's size."""
        centre = coarse_b1hw.detach().clamp(min=1e-2)
        if self.full_size:
            size = images_bv3hw.shape[-2:]
            centre = F.interpolate(centre.log(), size=size, mode="bilinear", align_corners=False).exp()
            decoder_bchw = F.interpolate(self.context(decoder_bchw), size=size, mode="bilinear", align_corners=False)
        volume = self.cost(stem_bvchw, centre, K_b44, src_T_ref_bs44, images_bv3hw)
        logits = self.refine(torch.cat([volume, decoder_bchw], 1))
        weights = torch.softmax(logits[:, :self.hypotheses], dim=1)
        log_step = (weights * self.offsets(centre)).sum(1, keepdim=True)
        if self.residual:
            log_step = log_step + self.spacing * torch.tanh(logits[:, self.hypotheses:])
        return centre * torch.exp(log_step)
