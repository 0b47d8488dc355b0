"""The self-supervised loss prefers the true depth, and adaptation lowers it."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from smapkit_plugins.networks.adaptation import (AdaptOptions, adapt_networks, photometric_error,
                                                 self_supervised_loss, warp_into_reference)
from smapkit_plugins.networks.completion import CompletionNet
from smapkit_plugins.networks.mvs import MVSNet

from .conftest import SMALL_COMPLETION, small_mvs


def test_identity_warp_reproduces_the_reference(batch):
    ref = batch["images"][:, 0]
    warped, valid = warp_into_reference(ref, batch["depth"][:, 0].clamp(min=0.5), batch["K"], torch.eye(4)[None])
    assert valid[..., 1:-1, 1:-1].all()
    assert photometric_error(ref, warped)[..., 2:-2, 2:-2].max() < 1e-3


def test_loss_is_lowest_at_the_true_depth(batch):
    gt = batch["depth"][:, 0]
    filled = torch.where(gt > 0, gt, gt[gt > 0].median())
    opts = AdaptOptions(w_sparse=0.0, w_smooth=0.0)
    args = (batch["images"], batch["K"], batch["world_T_cam"], torch.zeros_like(gt), opts)
    at_truth = self_supervised_loss(filled, *args)["photometric"]
    for factor in (0.7, 1.4):
        assert self_supervised_loss(filled * factor, *args)["photometric"] > at_truth


def test_sparse_term_is_zero_where_depth_matches_the_points(batch):
    gt = batch["depth"][:, 0].clamp(min=0.5)
    sparse = torch.where(torch.rand_like(gt) < 0.01, gt, torch.zeros_like(gt))
    terms = self_supervised_loss(gt, batch["images"], batch["K"], batch["world_T_cam"], sparse, AdaptOptions())
    assert terms["sparse"] < 1e-6
    assert self_supervised_loss(gt * 1.2, batch["images"], batch["K"], batch["world_T_cam"], sparse,
                                AdaptOptions())["sparse"] > 0.15


def test_adaptation_lowers_the_loss_on_its_windows(window):
    torch.manual_seed(0)
    completion = CompletionNet(SMALL_COMPLETION)
    mvs = MVSNet(small_mvs(volume="prior", fuse="decoder", prior_residual=True,
                           prior_feature_channels=completion.feature_channels))
    result = adapt_networks(completion, mvs, [window], 64, 96, AdaptOptions(steps=15, lr=1e-3, log_every=5),
                            torch.device("cpu"))
    assert result["after"]["loss"] < result["before"]["loss"]
    assert [h["step"] for h in result["history"]] == [1, 5, 10, 15]
