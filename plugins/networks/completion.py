"""The single-view depth-completion network of SPA-MVSNet (paper, section 3.2).

Sparse depth ``z`` with validity ``v`` first goes through a sparse-to-dense module (Wong et
al.): min-pooling (of the valid points only) and max-pooling at several kernel sizes, then
1x1 convolutions, which turn isolated points into a coarse dense map. Two encoders of
downsampling VGG blocks read the RGB image and that coarse map; a decoder with skip
connections from both predicts dense log-depth at the input resolution and keeps its
hierarchical feature maps, which SPA-MVSNet fuses into its own decoder.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

from smapkit_plugins.networks.blocks import PyramidEncoder, VGGBlock, normalise_rgb, upsample_to

#: depth is divided by this before entering the network (metres -> about unit scale)
DEPTH_SCALE = 5.0


@dataclass
class CompletionNetConfig:
    """Architecture of the completion network (stored in every checkpoint)."""

    min_pool_sizes: tuple = (5, 7, 9, 11, 13)
    """Kernel sizes of the min-pooling of valid sparse depth."""
    max_pool_sizes: tuple = (15, 17)
    """Kernel sizes of the max-pooling."""
    sparse_channels: int = 8
    """Channels after the 1x1 convolutions of the sparse-to-dense module."""
    image_channels: tuple = (16, 32, 64, 96, 128)
    """Image encoder channels at strides 2 .. 32."""
    depth_channels: tuple = (8, 16, 32, 48, 64)
    """Depth encoder channels at strides 2 .. 32."""
    decoder_channels: tuple = (96, 64, 48, 24, 12)
    """Decoder channels at strides 16, 8, 4, 2, 1 (coarse to fine)."""
    min_depth: float = 0.1
    max_depth: float = 10.0


def _pool_max(x_bchw: torch.Tensor, k: int) -> torch.Tensor:
    """Square k x k max-pooling, stride 1, same size (separable: rows then columns)."""
    x_bchw = F.max_pool2d(x_bchw, (k, 1), 1, (k // 2, 0))
    return F.max_pool2d(x_bchw, (1, k), 1, (0, k // 2))


def sparse_pools(depth_b1hw: torch.Tensor, min_sizes, max_sizes) -> torch.Tensor:
    """Min-pooled (valid points only) and max-pooled sparse depth, (B, len(min)+len(max), H, W);
    pixels no point reaches are 0."""
    valid = depth_b1hw > 0
    big = torch.finfo(depth_b1hw.dtype).max / 4
    masked = torch.where(valid, depth_b1hw, torch.full_like(depth_b1hw, big))
    outs = []
    # max-pooling composes (a k1 window pooled again by k2 - k1 + 1 is a k2 window), so each
    # size pools the previous result with the small difference kernel
    m, prev = -masked, 1
    for k in sorted(min_sizes):
        m = _pool_max(m, k - prev + 1)
        prev = k
        outs.append(torch.where(-m < big / 2, -m, torch.zeros_like(m)))
    m, prev = depth_b1hw, 1
    for k in sorted(max_sizes):
        m = _pool_max(m, k - prev + 1)
        prev = k
        outs.append(m)
    return torch.cat(outs, 1)


class SparseToDense(nn.Module):
    """[sparse depth, validity] (B, 2, H, W) -> coarse dense features (B, C, H, W)."""

    def __init__(self, cfg: CompletionNetConfig) -> None:
        super().__init__()
        self.min_sizes, self.max_sizes = tuple(cfg.min_pool_sizes), tuple(cfg.max_pool_sizes)
        n = len(self.min_sizes) + len(self.max_sizes)
        self.reduce = nn.Sequential(nn.Conv2d(n + 2, 2 * cfg.sparse_channels, 1), nn.LeakyReLU(0.2, inplace=True),
                                    nn.Conv2d(2 * cfg.sparse_channels, cfg.sparse_channels, 1),
                                    nn.LeakyReLU(0.2, inplace=True))
        self.out_channels = cfg.sparse_channels + 2

    def forward(self, depth_b1hw: torch.Tensor) -> torch.Tensor:
        z = depth_b1hw / DEPTH_SCALE
        valid = (z > 0).to(z.dtype)
        pools = sparse_pools(z, self.min_sizes, self.max_sizes)
        return torch.cat([self.reduce(torch.cat([z, valid, pools], 1)), z, valid], 1)


@dataclass
class CompletionOutput:
    """``depth_b1hw`` metres at the input size; ``features``: decoder maps finest first,
    (B, C_i, H / 2^i, W / 2^i) for i = 0..4."""

    depth_b1hw: torch.Tensor
    features: list = field(default_factory=list)


class CompletionNet(nn.Module):
    """Image (B, 3, H, W) in [0, 1] + sparse depth (B, 1, H, W) metres -> dense depth.

    H and W must be multiples of 32.
    """

    def __init__(self, cfg: CompletionNetConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or CompletionNetConfig()
        self.sparse = SparseToDense(cfg)
        self.image_encoder = PyramidEncoder(3, tuple(cfg.image_channels))
        self.depth_encoder = PyramidEncoder(self.sparse.out_channels, tuple(cfg.depth_channels))
        skips = [i + d for i, d in zip(cfg.image_channels, cfg.depth_channels)]  # strides 2..32
        dec = tuple(cfg.decoder_channels)
        # decoder level j (stride 16 / 2^j) takes the upsampled coarser map + the skip at that stride
        ins_up = [skips[-1]] + list(dec[:-1])
        ins_skip = skips[-2::-1] + [self.sparse.out_channels]  # strides 16, 8, 4, 2, then full res
        self.decoder = nn.ModuleList(VGGBlock(u + s, c, 1) for u, s, c in zip(ins_up, ins_skip, dec))
        self.head = nn.Conv2d(dec[-1], 1, 3, 1, 1)
        self.feature_channels = tuple(reversed(dec))  # finest first

    def forward(self, image_b3hw: torch.Tensor, sparse_b1hw: torch.Tensor) -> CompletionOutput:
        coarse = self.sparse(sparse_b1hw)
        img = self.image_encoder(normalise_rgb(image_b3hw))
        dep = self.depth_encoder(coarse)
        skips = [torch.cat([a, b], 1) for a, b in zip(img, dep)]
        x = skips[-1]
        feats = []
        for level, skip in zip(self.decoder, skips[-2::-1] + [coarse]):
            x = level(torch.cat([upsample_to(x, skip), skip], 1))
            feats.append(x)
        c = self.cfg
        mid = 0.5 * (math.log(c.min_depth) + math.log(c.max_depth))
        half = 0.5 * (math.log(c.max_depth) - math.log(c.min_depth))
        log_depth = mid + half * torch.tanh(self.head(x))
        return CompletionOutput(log_depth.exp(), feats[::-1])
