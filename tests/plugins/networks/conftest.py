"""Small networks and one real training tuple (rendered synthetic frames) for the network tests."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from smapkit.core.geometry import sparse_depth_map
from smapkit.testing import window_with_sources
from smapkit_plugins.networks.completion import CompletionNetConfig
from smapkit_plugins.networks.inputs import K_tensor, image_tensor, resize_sparse_depth
from smapkit_plugins.networks.mvs import MVSNetConfig

H, W = 64, 96

SMALL_COMPLETION = CompletionNetConfig(image_channels=(8, 8, 16, 16, 16), depth_channels=(4, 4, 8, 8, 8),
                                       decoder_channels=(16, 16, 8, 8, 8), sparse_channels=4)
SMALL_MVS = dict(num_hypotheses=16, image_channels=(8, 8, 16, 16, 16), encoder_channels=(16, 16, 16, 16),
                 decoder_channels=(16, 16, 16, 8), mlp_channels=(8,), matching_channels=8,
                 prior_feature_channels=(8, 8, 8, 16, 16))


def small_mvs(**kw) -> MVSNetConfig:
    return MVSNetConfig(**{**SMALL_MVS, **kw})


@pytest.fixture(scope="session")
def window():
    return window_with_sources(num_sources=3)


@pytest.fixture(scope="session")
def batch(window) -> dict:
    return make_batch(window)


def make_batch(window) -> dict:
    """One tuple as the training app batches it: (1, V, ...) tensors at H x W."""
    views = (window.reference,) + tuple(window.sources)
    ref = window.reference
    poses = np.stack([kf.world_T_cam for kf in views])
    rel = np.linalg.inv(poses[0]) @ poses
    gt = [torch.from_numpy(np.ascontiguousarray(kf.gt_depth)) for kf in views]
    depth = torch.stack([torch.nn.functional.interpolate(d[None, None], size=(H, W), mode="nearest")[0] for d in gt])
    sparse = resize_sparse_depth(sparse_depth_map(ref.observations, ref.camera), H, W)
    return {"images": torch.stack([image_tensor(kf.image, H, W) for kf in views])[None],
            "depth": depth[None], "K": K_tensor(ref.camera, H, W)[None],
            "world_T_cam": torch.from_numpy(rel.astype(np.float32))[None],
            "sparse": torch.from_numpy(sparse)[None, None]}
