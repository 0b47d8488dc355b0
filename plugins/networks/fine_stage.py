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
"""
from __future__ import annotations

import torch
import torch.nn as nn

from smapkit_plugins.networks.blocks import conv_bn_act
from smapkit_plugins.networks.cost_volume import CostVolume


class FineStage(nn.Module):
    """See the module docstring.

    Args:
        stem_channels: channels of the matching encoder's stride-2 map.
        decoder_channels: channels of the decoder's stride-2 features.
        hypotheses: D, hypotheses per pixel.
        spacing: log-depth step between hypotheses (0.02: +-11 % for D = 12).
        channels: matching feature channels at 1/2.
        width: channels of the refinement CNN.
    """

    def __init__(self, stem_channels: int, decoder_channels: int, hypotheses: int = 12, spacing: float = 0.02,
                 channels: int = 8, width: int = 32) -> None:
        super().__init__()
        if hypotheses < 2 or spacing <= 0:
            raise ValueError("FineStage: hypotheses must be >= 2 and spacing > 0")
        self.hypotheses, self.spacing = hypotheses, spacing
        self.matching = nn.Sequential(conv_bn_act(stem_channels, 16, 3, 1), nn.Conv2d(16, channels, 1))
        self.volume = CostVolume("dot", with_share=True)          # no parameters
        self.refine = nn.Sequential(conv_bn_act(2 * hypotheses + decoder_channels, width, 3, 1),
                                    conv_bn_act(width, width, 3, 1), nn.Conv2d(width, hypotheses, 3, 1, 1))
        nn.init.zeros_(self.refine[-1].weight)
        nn.init.zeros_(self.refine[-1].bias)

    def offsets(self, like: torch.Tensor) -> torch.Tensor:
        """(1, D, 1, 1) log-depth offsets of the hypotheses, centred on 0."""
        k = torch.arange(self.hypotheses, device=like.device, dtype=like.dtype) - (self.hypotheses - 1) / 2
        return (self.spacing * k).view(1, -1, 1, 1)

    def cost(self, stem_bvchw: torch.Tensor, centre_b1hw: torch.Tensor, K_b44: torch.Tensor,
             src_T_ref_bs44: torch.Tensor) -> torch.Tensor:
        """Steps 1-3: (B, 2D, h, w), the mean normalised dot product per hypothesis, then the
        share of sources that see it. ``stem_bvchw`` (B, V, C, h, w), view 0 the reference;
        ``centre_b1hw`` metres; ``K_b44`` intrinsics at (h, w); ``src_T_ref_bs44`` (B, V-1, 4, 4)."""
        b, v, c, h, w = stem_bvchw.shape
        feats = self.matching(stem_bvchw.reshape(b * v, c, h, w))
        feats = feats.view(b, v, *feats.shape[1:])
        hyp = centre_b1hw * self.offsets(centre_b1hw).exp()                          # (B, D, h, w)
        return self.volume(feats[:, 0], feats[:, 1:], hyp, K_b44, torch.linalg.inv(K_b44), src_T_ref_bs44)

    def forward(self, stem_bvchw: torch.Tensor, coarse_b1hw: torch.Tensor, decoder_bchw: torch.Tensor,
                K_b44: torch.Tensor, src_T_ref_bs44: torch.Tensor) -> torch.Tensor:
        """As :meth:`cost`, with ``coarse_b1hw`` the depth to refine (not differentiated) and
        ``decoder_bchw`` (B, C, h, w) the decoder's features; returns (B, 1, h, w) metres."""
        centre = coarse_b1hw.detach().clamp(min=1e-2)
        volume = self.cost(stem_bvchw, centre, K_b44, src_T_ref_bs44)
        weights = torch.softmax(self.refine(torch.cat([volume, decoder_bchw], 1)), dim=1)
        return centre * torch.exp((weights * self.offsets(centre)).sum(1, keepdim=True))
