"""Torch device choice shared by network plugins and the training app; the CPU thread budget
of a run (the libraries' thread pools)."""
from __future__ import annotations

import os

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


def set_thread_budget(torch_threads: int | None = None, opencv: int | None = None,
                      open3d: int | None = None) -> dict:
    """Size the thread pools of torch (intra-op), OpenCV and Open3D (TBB), process-wide; None
    leaves a library as it is. Returns the effective counts: ``torch``, ``opencv``, ``open3d``
    and the machine's ``cpus`` (``metrics.json`` ``threads``)."""
    import cv2

    from smapkit.core.o3d import open3d as import_open3d

    for name, value in (("torch", torch_threads), ("opencv", opencv), ("open3d", open3d)):
        if value is not None and int(value) < 1:
            raise SmapkitError(f"pipeline.threads.{name} must be at least 1 (or null: the library's default), "
                               f"got {value}")
    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    if opencv is not None:
        cv2.setNumThreads(int(opencv))
    o3d = import_open3d()
    if open3d is not None:
        o3d.utility.set_max_threads(int(open3d))
    return {"torch": torch.get_num_threads(), "opencv": cv2.getNumThreads(),
            "open3d": o3d.utility.get_max_threads(), "cpus": os.cpu_count()}
