"""The self-supervised loss prefers the true depth, and adaptation lowers it and the depth
error on later frames it did not see."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from smapkit.core.interfaces import keyframe_windows
from smapkit.testing import build, small_sequence, without_ground_truth
from smapkit_plugins.networks.adaptation import (AdaptOptions, adapt_networks, photometric_error,
                                                 self_supervised_loss, warp_into_reference, window_sample)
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


def test_pseudo_labels_pull_the_depth_to_the_confirmed_pixels_only(batch):
    """``w_pseudo``: zero where the depth equals the labels, the log error where it does not,
    and pixels without a label (0) add nothing."""
    gt = batch["depth"][:, 0].clamp(min=0.5)
    labels = torch.where(torch.rand_like(gt) < 0.3, gt, torch.zeros_like(gt))
    args = (batch["images"], batch["K"], batch["world_T_cam"], torch.zeros_like(gt))
    opts = AdaptOptions(w_pseudo=1.0)
    assert self_supervised_loss(gt, *args, opts, labels)["pseudo"] < 1e-6
    off = self_supervised_loss(gt * 1.2, *args, opts, labels)
    assert off["pseudo"] == pytest.approx(np.log(1.2), rel=1e-4)
    unlabelled = torch.where(labels > 0, gt, gt * 3.0)                 # wrong only where there is no label
    assert self_supervised_loss(unlabelled, *args, opts, labels)["pseudo"] < 1e-6
    without = self_supervised_loss(gt * 1.2, *args, AdaptOptions(w_pseudo=0.0))
    assert "pseudo" not in without and off["loss"] == pytest.approx(float(without["loss"]) + np.log(1.2), rel=1e-4)


@pytest.fixture(scope="module")
def windows():
    """The small sequence's keyframe windows in time order (as a mapping run makes them)."""
    _, dataset = small_sequence()
    return [w for w in keyframe_windows(dataset, build("tracker", "groundtruth"), build("keyframes", "penalty"))
            if w.sources]


def abs_rel(completion, mvs, windows) -> float:
    """Mean AbsRel of the networks' depth against each reference keyframe's ground truth."""
    completion.eval()
    mvs.eval()
    errors = []
    with torch.no_grad():
        for w in windows:
            s = window_sample(w, 64, 96, max_sources=3)
            prior = completion(s.images[:, 0], s.sparse)
            depth = mvs(s.images, s.K, s.poses, prior.depth_b1hw, list(prior.features)).depth_b1hw
            gt = F.interpolate(torch.from_numpy(np.ascontiguousarray(w.reference.gt_depth))[None, None],
                               size=depth.shape[-2:], mode="nearest")
            valid = gt > 0
            errors.append(float(((depth - gt).abs()[valid] / gt[valid]).mean()))
    return float(np.mean(errors))


def test_adaptation_improves_depth_on_later_frames_it_did_not_see(windows):
    """Adapted on the first five windows (no ground truth), scored on the later ones: every
    keyframe of the adaptation windows precedes every held-out reference."""
    adapt_on, held_out = windows[:5], windows[5:]
    assert len(held_out) >= 3
    first_held = min(w.reference.keyframe_id for w in held_out)
    assert all(k.keyframe_id < first_held for w in adapt_on for k in (w.reference, *w.sources))
    torch.manual_seed(0)
    completion = CompletionNet(SMALL_COMPLETION)
    mvs = MVSNet(small_mvs(volume="prior", fuse="decoder", prior_residual=True,
                           prior_feature_channels=completion.feature_channels))
    before = abs_rel(completion, mvs, held_out)
    result = adapt_networks(completion, mvs, [without_ground_truth(w) for w in adapt_on], 64, 96,
                            AdaptOptions(steps=15, lr=1e-3, log_every=5), torch.device("cpu"))
    after = abs_rel(completion, mvs, held_out)
    assert result["after"]["loss"] < result["before"]["loss"]
    assert [h["step"] for h in result["history"]] == [1, 5, 10, 15]
    # measured held-out AbsRel 0.696 -> 0.224 (x0.32; 0.620 -> 0.184 with init seed 1); limit x0.6
    assert after < 0.6 * before, (before, after)


def test_adapting_with_pseudo_labels_needs_one_per_window(windows):
    completion = CompletionNet(SMALL_COMPLETION)
    mvs = MVSNet(small_mvs(volume="prior", fuse="decoder", prior_residual=True,
                           prior_feature_channels=completion.feature_channels))
    with pytest.raises(ValueError, match="pseudo-label per window"):
        adapt_networks(completion, mvs, [without_ground_truth(w) for w in windows[:2]], 64, 96,
                       AdaptOptions(steps=1, w_pseudo=1.0), torch.device("cpu"), pseudo=[np.zeros((120, 160))])
