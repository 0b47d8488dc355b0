"""Torch device choice shared by network plugins and the training app."""
from __future__ import annotations

import torch

from smapkit.core.errors import SmapkitError


def resolve_device(name: str = "auto") -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; ``"cpu"``, ``"cuda"``, ``"cuda:1"`` as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise SmapkitError(f"unknown device '{name}'; use auto, cpu or cuda[:N]") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SmapkitError(f"device '{name}' asked for but CUDA is not available here; use device=auto or cpu")
    return device
