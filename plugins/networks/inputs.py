"""Turning stage payloads (numpy images, sparse depth, keyframes) into network tensors."""
from __future__ import annotations

import cv2
import numpy as np
import torch

from smapkit.core.geometry import resize_sparse_depth  # noqa: F401 (the networks' input step)
from smapkit.core.types import PinholeCamera


def working_size(camera: PinholeCamera, height: int, width: int = 0, multiple: int = 32) -> tuple[int, int]:
    """(height, width) of the network input: ``width=0`` keeps the camera's aspect ratio,
    rounded to a multiple of ``multiple``."""
    if width <= 0:
        width = max(multiple, int(round(height * camera.width / camera.height / multiple)) * multiple)
    return height, width


def image_tensor(image: np.ndarray, height: int, width: int) -> torch.Tensor:
    """HxW(x3) uint8 -> (3, height, width) float RGB in [0, 1] (gray is repeated)."""
    rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    if rgb.shape[:2] != (height, width):
        rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0


def K_tensor(camera: PinholeCamera, height: int, width: int) -> torch.Tensor:
    """4x4 float32 intrinsics of ``camera`` resized to ``width`` x ``height``."""
    K = np.eye(4, dtype=np.float32)
    K[:3, :3] = camera.scaled(width, height).K
    return torch.from_numpy(K)


def upsample_depth(depth_b1hw: torch.Tensor, height: int, width: int) -> np.ndarray:
    """(1, 1, h, w) -> HxW float32 numpy at the camera's size (bilinear)."""
    if depth_b1hw.shape[-2:] != (height, width):
        depth_b1hw = torch.nn.functional.interpolate(depth_b1hw, size=(height, width), mode="bilinear",
                                                     align_corners=False)
    return depth_b1hw[0, 0].float().cpu().numpy().astype(np.float32)
