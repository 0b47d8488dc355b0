"""Convolution blocks shared by the completion and MVS networks."""
from __future__ import annotations

import copy

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval

#: ImageNet statistics used to normalise RGB in [0, 1]
RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)


def normalise_rgb(image_b3hw: torch.Tensor) -> torch.Tensor:
    """RGB in [0, 1] (B, 3, H, W) -> zero-mean, unit-std per channel."""
    mean = image_b3hw.new_tensor(RGB_MEAN).view(1, 3, 1, 1)
    std = image_b3hw.new_tensor(RGB_STD).view(1, 3, 1, 1)
    return (image_b3hw - mean) / std


def gray(image_b3hw: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB -> (B, 1, H, W) luminance."""
    w = image_b3hw.new_tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    return (image_b3hw * w).sum(1, keepdim=True)


def conv_bn_act(c_in: int, c_out: int, kernel: int = 3, stride: int = 1, act: bool = True) -> nn.Sequential:
    """Conv (no bias) + BatchNorm + LeakyReLU(0.2)."""
    layers: list[nn.Module] = [nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, bias=False),
                               nn.BatchNorm2d(c_out)]
    if act:
        layers.append(nn.LeakyReLU(0.2, inplace=True))
    return nn.Sequential(*layers)


class VGGBlock(nn.Sequential):
    """Two 3x3 conv-bn-act layers, the first with ``stride`` (a downsampling VGG block)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 2) -> None:
        super().__init__(conv_bn_act(c_in, c_out, 3, stride), conv_bn_act(c_out, c_out, 3, 1))


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convs with a (projected) identity shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.body = nn.Sequential(conv_bn_act(c_in, c_out, 3, stride), conv_bn_act(c_out, c_out, 3, 1, act=False))
        self.shortcut = (nn.Identity() if stride == 1 and c_in == c_out
                         else conv_bn_act(c_in, c_out, 1, stride, act=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.leaky_relu(self.body(x) + self.shortcut(x), 0.2)


class PyramidEncoder(nn.Module):
    """A stack of downsampling VGG blocks: features at strides 2, 4, 8, ... finest first.

    Args:
        c_in: input channels.
        channels: output channels per level (level i has stride 2^(i+1)).
    """

    def __init__(self, c_in: int, channels: tuple[int, ...]) -> None:
        super().__init__()
        self.channels = tuple(channels)
        ins = (c_in,) + self.channels[:-1]
        self.levels = nn.ModuleList(VGGBlock(a, b, 2) for a, b in zip(ins, self.channels))

    def forward(self, x_bchw: torch.Tensor) -> list[torch.Tensor]:
        feats = []
        for level in self.levels:
            x_bchw = level(x_bchw)
            feats.append(x_bchw)
        return feats


def upsample_to(x_bchw: torch.Tensor, like_bchw: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Resize ``x`` to the spatial size of ``like``."""
    if x_bchw.shape[-2:] == like_bchw.shape[-2:]:
        return x_bchw
    if mode == "nearest":
        return F.interpolate(x_bchw, size=like_bchw.shape[-2:], mode="nearest")
    return F.interpolate(x_bchw, size=like_bchw.shape[-2:], mode=mode, align_corners=False)


def folded_for_inference(module: nn.Module) -> nn.Module:
    """An eval-mode copy of ``module`` with every BatchNorm folded into the convolution before
    it (same outputs to float rounding; 4 % faster in benchmarks/networks.py). The copy has other
    parameters than the original: train and save the original, run the copy."""
    fast = copy.deepcopy(module).eval()
    for seq in [m for m in fast.modules() if isinstance(m, nn.Sequential)]:
        for i in range(len(seq) - 1):
            if isinstance(seq[i], nn.Conv2d) and isinstance(seq[i + 1], nn.BatchNorm2d):
                seq[i] = fuse_conv_bn_eval(seq[i], seq[i + 1])
                seq[i + 1] = nn.Identity()
    return fast


def unit_channels(x_bchw: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """``F.normalize(x, dim=1)``: each pixel's channel vector at unit length (norm floored at
    ``eps``). Written out because PyTorch's CPU norm over a strided dim is slow: 17-23 ms
    against under 1 ms for a (3, 8, 192, 256) tensor, the same values to float rounding."""
    return x_bchw / x_bchw.square().sum(1, keepdim=True).sqrt().clamp_min(eps)
