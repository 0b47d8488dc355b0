"""The MVS network: SimpleRecon's design, and SPA-MVSNet's prior-guided variant.

``MVSNet`` (a :class:`torch.nn.Module`, not the stage interface of the same idea) takes a
reference image, S source images, intrinsics and poses, and optionally a dense depth prior
with the completion decoder's features:

1. a matching encoder gives 16-channel features at 1/4 of the input for every view;
2. a cost volume (:mod:`.cost_volume`) over D hypotheses: fronto-parallel planes
   (``volume="planes"``, SimpleRecon) or surfaces around the prior (``volume="prior"``,
   SPA-MVSNet's DGCV), reduced to (B, D, H/4, W/4);
3. a cost-volume encoder of basic blocks at strides 4 .. 32 that concatenates a reference
   image pyramid at every level;
4. a decoder from stride 32 to half resolution predicting log-depth at strides 16, 8, 4 and 2
   (SimpleRecon's output is half the input size; the plugins upsample it). SPA-MVSNet
   concatenates the completion decoder's feature maps (the ``num_prior_features`` coarsest of
   those at strides 1, 2, 4, 8, 16; the full-resolution map average-pooled to stride 2) into
   the decoder (``fuse="decoder"``), the cost-volume encoder (``"encoder"``) or ``"both"``.

With a prior, ``prior_residual`` predicts log-depth as ``log(prior) + residual``. Without a
usable prior (no valid pixel) the prior-guided net falls back to the plain volume and the
absolute head.

5. (beyond the paper, ``fine_hypotheses > 0``) a fine matching stage (:mod:`.fine_stage`)
   refines the stride-2 depth with a narrow cost volume at half resolution; its depth is the
   last output (``fine_stride=1``: at the full working size). ``freeze_coarse`` (an attribute, not architecture) runs steps 1-4 without
   gradient, for training the fine stage alone on top of a trained network.
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
from dataclasses import dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

from smapkit_plugins.networks.blocks import (BasicBlock, PyramidEncoder, VGGBlock, conv_bn_act, gray, normalise_rgb,
                                             upsample_to)
from smapkit_plugins.networks.cost_volume import CostVolume, fronto_parallel_hypotheses, prior_guided_hypotheses
from smapkit_plugins.networks.fine_stage import FineStage

log = logging.getLogger(__name__)

_VOLUMES = ("planes", "prior")
_FUSE = ("none", "encoder", "decoder", "both")


@dataclass
class MatchingSettings:
    """The matching choices of an MVS network that its training config exposes."""

    num_hypotheses: int = 64
    min_depth: float = 0.25
    max_depth: float = 5.0
    metadata: str = "full"
    """Cost-volume metadata: "full" (MLP over SimpleRecon-style metadata) or "dot"."""
    zncc: bool = False
    """Add the gray images' 3x3 ZNCC to the "full" metadata (beyond the paper: matching that is
    invariant to exposure without training, :mod:`.cost_volume`)."""
    fine_hypotheses: int = 0
    """Hypotheses of the fine matching stage at 1/2 (0: none, the paper's network; beyond
    the paper, :mod:`.fine_stage`)."""
    fine_spacing: float = 0.02
    """Log-depth step between the fine stage's hypotheses."""
    fine_stride: int = 2
    """Resolution of the fine stage: 2 (half the working size, the first attempt) or 1 (full)."""
    fine_residual: bool = False
    """Add the fine stage's bounded residual to its expectation over hypotheses."""
    fine_sources: int = 0
    """The fine stage matches against at most this many sources (0: all)."""
    fine_width: int = 32
    """Channels of the fine stage's refinement CNN."""


@dataclass
class PriorSettings:
    """How an MVS network uses the completion prior (SPA-MVSNet's choices and ablations)."""

    volume: str = "planes"
    """"planes" (SimpleRecon) or "prior" (SPA-MVSNet's prior-guided volume, DGCV)."""
    interval: float = 0.04
    """Spacing of the prior-guided surfaces, metres (paper: 0.04; ablation 0.02, 0.075)."""
    fuse: str = "none"
    """Where the completion features go: "none", "encoder", "decoder" or "both"."""
    num_prior_features: int = 5
    """How many completion feature maps are fused (4: strides 2..16, 5: strides 1..16)."""
    prior_residual: bool = False
    """Predict log-depth relative to the prior when one is given."""


@dataclass
class MVSNetConfig(PriorSettings, MatchingSettings):
    """Architecture of the MVS network (stored in every checkpoint)."""

    mlp_channels: tuple = (16, 16)
    matching_channels: int = 12
    """Channels of the matching features at 1/4 (SimpleRecon: 16; 12 keeps 7 sources within the CPU budget)."""
    image_channels: tuple = (16, 24, 40, 64, 96)
    """Reference image pyramid at strides 2 .. 32."""
    encoder_channels: tuple = (48, 64, 96, 128)
    """Cost-volume encoder at strides 4, 8, 16, 32."""
    decoder_channels: tuple = (96, 64, 48, 24)
    """Decoder at strides 16, 8, 4, 2."""
    prior_feature_channels: tuple = (12, 24, 48, 64, 96)
    """Channels of the completion feature maps, finest first (must match the completer)."""


def settings_of(cfg, *kinds) -> dict:
    """The fields of the settings classes ``kinds`` read from ``cfg`` (a task config)."""
    return {f.name: getattr(cfg, f.name) for kind in kinds for f in dataclasses.fields(kind)}


@dataclass
class MVSOutput:
    """``depths``: (B, 1, H_i, W_i) metres at strides 16, 8, 4, 2 (coarse to fine), then the
    fine stage's at stride 2 when the network has one."""

    depths: list = field(default_factory=list)

    @property
    def depth_b1hw(self) -> torch.Tensor:
        return self.depths[-1]


def scale_intrinsics(K_b44: torch.Tensor, factor: float) -> torch.Tensor:
    """Intrinsics of the image resized by ``factor`` (pixel-centre aligned, as PinholeCamera.scaled)."""
    K = K_b44.clone()
    K[:, 0, 0] *= factor
    K[:, 1, 1] *= factor
    K[:, 0, 2] = (K[:, 0, 2] + 0.5) * factor - 0.5
    K[:, 1, 2] = (K[:, 1, 2] + 0.5) * factor - 0.5
    return K


class MVSNet(nn.Module):
    """See the module docstring. Input H and W must be multiples of 32."""

    def __init__(self, cfg: MVSNetConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or MVSNetConfig()
        if cfg.volume not in _VOLUMES or cfg.fuse not in _FUSE:
            raise ValueError(f"MVSNet: volume must be one of {_VOLUMES} and fuse one of {_FUSE}")
        if cfg.fuse != "none" and not 1 <= cfg.num_prior_features <= 5:
            raise ValueError("MVSNet: num_prior_features must be 1..5")
        m = cfg.matching_channels
        self.matching = nn.Sequential(conv_bn_act(3, 16, 5, 2), conv_bn_act(16, 32, 3, 2), conv_bn_act(32, 32, 3, 1),
                                      nn.Conv2d(32, m, 1))
        self.image_pyramid = PyramidEncoder(3, tuple(cfg.image_channels))
        self.cost_volume = CostVolume(cfg.metadata, tuple(cfg.mlp_channels), zncc=cfg.zncc)
        img = tuple(cfg.image_channels)               # strides 2, 4, 8, 16, 32
        enc = tuple(cfg.encoder_channels)             # strides 4, 8, 16, 32
        pf = self._prior_channels_by_stride()        # stride -> channels of fused completion maps
        fuse_enc = cfg.fuse in ("encoder", "both")
        fuse_dec = cfg.fuse in ("decoder", "both")
        self.fuse_encoder, self.fuse_decoder = fuse_enc, fuse_dec
        # encoder level i runs at stride 4 * 2^i on the (pooled) previous level, the image pyramid
        # at that stride and, when fusing into the encoder, the completion maps (finer ones pooled to 4)
        enc_prior = [sum(c for s, c in pf.items() if s <= 4) if fuse_enc else 0] + \
                    [pf.get(s, 0) if fuse_enc else 0 for s in (8, 16, 32)]
        enc_in = [cfg.num_hypotheses + img[1] + enc_prior[0]]
        enc_in += [enc[i - 1] + img[i + 1] + enc_prior[i] for i in range(1, 4)]
        self.encoder = nn.ModuleList(
            nn.Sequential(BasicBlock(enc_in[i], enc[i]), BasicBlock(enc[i], enc[i]))
            for i in range(4))
        # decoder: strides 16, 8, 4, 2; skips from the encoder (16, 8, 4) or the image pyramid (2);
        # a fused full-resolution completion map joins the stride-2 level, average-pooled
        dec = tuple(cfg.decoder_channels)
        if len(dec) != 4:
            raise ValueError("MVSNet: decoder_channels needs 4 entries (strides 16, 8, 4, 2)")
        skip_c = {16: enc[2], 8: enc[1], 4: enc[0], 2: img[0]}
        dec_prior = {s: (pf.get(s, 0) + (pf.get(1, 0) if s == 2 else 0)) if fuse_dec else 0 for s in skip_c}
        ups = [enc[3]] + list(dec[:-1])
        self.decoder = nn.ModuleList(VGGBlock(u + skip_c[s] + dec_prior[s], c, 1)
                                     for u, s, c in zip(ups, (16, 8, 4, 2), dec))
        self.heads = nn.ModuleList(nn.Conv2d(c, 1, 3, 1, 1) for c in dec)
        self.fine = None
        if cfg.fine_hypotheses > 0:
            if cfg.fine_stride not in (1, 2):
                raise ValueError("MVSNet: fine_stride must be 1 or 2")
            self.fine = FineStage(self.matching[0][0].out_channels, dec[-1], cfg.fine_hypotheses, cfg.fine_spacing,
                                  width=cfg.fine_width, full_size=cfg.fine_stride == 1, residual=cfg.fine_residual,
                                  sources=cfg.fine_sources)
        self.freeze_coarse = False

    def _prior_channels_by_stride(self) -> dict[int, int]:
        cfg = self.cfg
        if cfg.fuse == "none":
            return {}
        strides = (1, 2, 4, 8, 16)
        chans = tuple(cfg.prior_feature_channels)
        keep = strides[5 - cfg.num_prior_features:]
        return {s: chans[strides.index(s)] for s in keep}

    def forward(self, images_bv3hw: torch.Tensor, K_b44: torch.Tensor, world_T_cam_bv44: torch.Tensor,
                prior_b1hw: torch.Tensor | None = None, prior_features: list | None = None) -> MVSOutput:
        """``images_bv3hw`` RGB in [0, 1], view 0 the reference; ``K_b44`` at the input size;
        ``world_T_cam_bv44`` camera-to-world; ``prior_b1hw`` metres (0 = none) at the input size;
        ``prior_features`` the completion decoder maps, finest first (strides 1 .. 16)."""
        frozen = self.fine is not None and self.freeze_coarse
        with torch.no_grad() if frozen else contextlib.nullcontext():
            depths, decoded, stem, src_T_ref, rgb = self._coarse(images_bv3hw, K_b44, world_T_cam_bv44,
                                                                 prior_b1hw, prior_features)
        if self.fine is not None:
            depths.append(self._fine(images_bv3hw.shape, K_b44, depths[-1], decoded, stem, src_T_ref, rgb))
        return MVSOutput(depths)

    def _fine(self, shape, K_b44, depth2_b1hw, decoded, stem, src_T_ref, rgb) -> torch.Tensor:
        """Step 5 at ``fine_stride`` on :meth:`_coarse`'s outputs (``shape`` the images' (B, V,
        3, H, W)): (B, 1, H/s, W/s) metres."""
        b, v, _, h, w = shape
        stem = stem.view(b, v, *stem.shape[1:])
        if self.cfg.fine_stride == 2:
            return self.fine(stem, depth2_b1hw, decoded, scale_intrinsics(K_b44, 0.5), src_T_ref)
        return self.fine(stem, depth2_b1hw, decoded, K_b44, src_T_ref, rgb.view(b, v, 3, h, w))

    def _coarse(self, images_bv3hw, K_b44, world_T_cam_bv44, prior_b1hw, prior_features):
        """Steps 1-4: (depths at strides 16 .. 2, the stride-2 decoder features, the matching
        encoder's stride-2 map of every view (B*V, C, H/2, W/2), src_T_ref (B, S, 4, 4), the
        normalised images (B*V, 3, H, W))."""
        cfg = self.cfg
        b, v, _, h, w = images_bv3hw.shape
        x = normalise_rgb(images_bv3hw.reshape(b * v, 3, h, w))
        stem = self.matching[0](x)
        match = self.matching[1:](stem)
        match = match.view(b, v, *match.shape[1:])
        K4 = scale_intrinsics(K_b44, 0.25)
        invK4 = torch.linalg.inv(K4)
        cam_T_world = torch.linalg.inv(world_T_cam_bv44)
        src_T_ref = cam_T_world[:, 1:] @ world_T_cam_bv44[:, :1]                      # (B, S, 4, 4)
        h4, w4 = match.shape[-2:]
        prior4 = None
        use_prior = prior_b1hw is not None and bool((prior_b1hw > 0).any())
        if use_prior:
            prior4 = F.interpolate(prior_b1hw, size=(h4, w4), mode="nearest")
        if cfg.volume == "prior" and use_prior:
            hyp = prior_guided_hypotheses(prior4, cfg.num_hypotheses, cfg.interval)
        else:
            if cfg.volume == "prior":
                log.warning("mvs: no valid prior depth; using the plain plane-sweep volume")
            hyp = fronto_parallel_hypotheses(cfg.num_hypotheses, cfg.min_depth, cfg.max_depth, b, h4, w4,
                                             images_bv3hw.device, images_bv3hw.dtype)
        gray4 = None
        if cfg.zncc:   # the views' luminance at the volume's scale, (B, V, 1, h/4, w/4)
            gray4 = F.adaptive_avg_pool2d(gray(images_bv3hw.reshape(b * v, 3, h, w)), (h4, w4)).view(b, v, 1, h4, w4)
        volume = self.cost_volume(match[:, 0], match[:, 1:], hyp, K4, invK4, src_T_ref, gray4)
        pyramid = self.image_pyramid(x.view(b, v, 3, h, w)[:, 0])                    # strides 2 .. 32
        feats = self._prior_maps(prior_features)
        enc_outs = []
        y = None
        for i, level in enumerate(self.encoder):
            stride = 4 * 2 ** i
            if i == 0:
                parts = [volume, pyramid[1]]
                if self.fuse_encoder:
                    parts += [F.adaptive_avg_pool2d(f, (h4, w4)) for s, f in feats.items() if s <= 4]
            else:
                y = F.avg_pool2d(y, 2)
                parts = [y, upsample_to(pyramid[i + 1], y)]
                if self.fuse_encoder and stride in feats:
                    parts.append(upsample_to(feats[stride], y))
            y = level(torch.cat(parts, 1))
            enc_outs.append(y)
        skips = {16: enc_outs[2], 8: enc_outs[1], 4: enc_outs[0], 2: pyramid[0]}
        base = math.log(cfg.min_depth * cfg.max_depth) / 2
        half = math.log(cfg.max_depth / cfg.min_depth) / 2
        z = enc_outs[3]
        depths = []
        for (stride, level), head in zip(zip((16, 8, 4, 2), self.decoder), self.heads):
            skip = skips[stride]
            parts = [upsample_to(z, skip), skip]
            if self.fuse_decoder and stride in feats:
                parts.append(feats[stride])
            if self.fuse_decoder and stride == 2 and 1 in feats:
                parts.append(F.avg_pool2d(feats[1], 2))
            z = level(torch.cat(parts, 1))
            out = head(z)
            if cfg.prior_residual and use_prior:
                log_prior = F.interpolate(prior_b1hw, size=out.shape[-2:], mode="nearest").clamp(min=1e-2).log()
                log_depth = log_prior + torch.tanh(out)
            else:
                log_depth = base + half * torch.tanh(out)
            depths.append(log_depth.exp())
        return depths, z, stem, src_T_ref, x

    def _prior_maps(self, prior_features) -> dict[int, torch.Tensor]:
        """The fused completion maps by stride (empty when not fusing or not given)."""
        if self.cfg.fuse == "none":
            return {}
        if not prior_features or len(prior_features) < 5:
            raise ValueError("mvs: this network fuses completion features but got "
                             f"{0 if not prior_features else len(prior_features)} maps (need 5, finest first)")
        wanted = self._prior_channels_by_stride()
        by_stride = dict(zip((1, 2, 4, 8, 16), prior_features))
        out = {}
        for s, c in wanted.items():
            f = by_stride[s]
            if f.shape[1] != c:
                raise ValueError(f"mvs: completion feature map at stride {s} has {f.shape[1]} channels, "
                                 f"the network expects {c}")
            out[s] = f
        return out
