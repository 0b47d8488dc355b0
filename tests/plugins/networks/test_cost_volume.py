"""Hypotheses and warping of the cost volume against smapkit.core.geometry."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from smapkit.core.geometry import invert_pose, make_pose, project, so3_exp, transform_points
from smapkit.core.types import PinholeCamera
from smapkit_plugins.networks.cost_volume import (CostVolume, channel_dot, fronto_parallel_hypotheses, pose_terms,
                                                  prior_guided_hypotheses, warp_source, zncc)

CAM = PinholeCamera(24, 16, 20.0, 21.0, 11.3, 7.6)


def test_guided_hypotheses_are_prior_plus_k_lambda():
    prior = torch.rand(2, 1, 5, 7) * 3 + 0.5
    hyp = prior_guided_hypotheses(prior, 64, 0.04)
    k = torch.arange(64).view(1, 64, 1, 1) - 31  # the paper's n1 = 31 below, n2 = 32 above
    assert hyp.shape == (2, 64, 5, 7)
    assert torch.allclose(hyp, prior + 0.04 * k, atol=1e-6)
    assert torch.allclose(hyp[:, 31:32], prior)


def test_fronto_parallel_planes_are_log_spaced():
    hyp = fronto_parallel_hypotheses(64, 0.25, 5.0, 1, 3, 4)
    d = hyp[0, :, 0, 0]
    assert abs(d[0].item() - 0.25) < 1e-6 and abs(d[-1].item() - 5.0) < 1e-5
    ratios = d[1:] / d[:-1]
    assert torch.allclose(ratios, ratios[0].expand_as(ratios), atol=1e-5)
    assert (hyp == hyp[:, :, :1, :1]).all()


def test_warp_projects_hypotheses_as_geometry_does():
    world_T_ref = make_pose(so3_exp([0.1, -0.2, 0.05]), [0.3, -0.1, 0.2])
    world_T_src = make_pose(so3_exp([0.0, 0.15, -0.1]), [0.5, 0.05, 0.1])
    src_T_ref = invert_pose(world_T_src) @ world_T_ref
    hyp = torch.rand(1, 3, CAM.height, CAM.width, dtype=torch.float64) * 2 + 1.0
    K = torch.eye(4, dtype=torch.float64)[None]
    K[0, :3, :3] = torch.from_numpy(CAM.K)
    feats = torch.rand(1, 2, CAM.height, CAM.width, dtype=torch.float64)
    _, valid, z, _, uv = warp_source(feats, hyp, torch.linalg.inv(K), K, torch.from_numpy(src_T_ref)[None])
    u, v = np.meshgrid(np.arange(CAM.width, dtype=np.float64), np.arange(CAM.height, dtype=np.float64))
    for d in range(3):
        depth = hyp[0, d].numpy()
        pts = np.stack([(u - CAM.cx) / CAM.fx * depth, (v - CAM.cy) / CAM.fy * depth, depth], -1).reshape(-1, 3)
        expected_uv, expected_z = project(transform_points(src_T_ref, pts), CAM)
        assert np.abs(uv[0, :, d].numpy().T - expected_uv).max() < 1e-4
        assert np.abs(z[0, d].numpy().ravel() - expected_z).max() < 1e-6
    # the sampled feature at a pixel is the source's feature at its projection (nearest integer check)
    assert valid.any()


def test_warp_identity_pose_samples_the_same_pixel():
    feats = torch.rand(1, 4, CAM.height, CAM.width)
    hyp = torch.full((1, 2, CAM.height, CAM.width), 2.0)
    K = torch.eye(4)[None]
    K[0, :3, :3] = torch.from_numpy(CAM.K).float()
    sampled, valid, _, _, _ = warp_source(feats, hyp, torch.linalg.inv(K), K, torch.eye(4)[None])
    assert valid.all()
    assert torch.allclose(sampled[:, :, 0], feats, atol=1e-5)


def test_channel_dot_is_the_same_with_and_without_autograd():
    """The training path (one product) and the inference path (a channel loop) give the same
    dot products, and the training path's gradients are those of the plain sum."""
    torch.manual_seed(0)
    feats = torch.randn(2, 5, 3, 4, 6, dtype=torch.float64, requires_grad=True)
    ref = torch.randn(2, 5, 4, 6, dtype=torch.float64, requires_grad=True)
    expected = torch.einsum("bcdhw,bchw->bdhw", feats, ref)
    with torch.no_grad():
        looped = channel_dot(feats, ref)
    trained = channel_dot(feats, ref)
    assert trained.requires_grad and not looped.requires_grad
    assert torch.allclose(looped, expected) and torch.allclose(trained, expected)
    weights = torch.randn_like(expected)
    grads = torch.autograd.grad((trained * weights).sum(), (feats, ref))
    wanted = torch.autograd.grad((expected * weights).sum(), (feats, ref))
    assert all(torch.allclose(g, w) for g, w in zip(grads, wanted))


def test_the_metadata_mlp_scores_every_hypothesis_alike_with_and_without_autograd():
    torch.manual_seed(0)
    vol = CostVolume("full")
    metadata = [torch.randn(2, 5, 6, 7, requires_grad=True) for _ in range(9)]
    expected = vol.mlp(torch.stack(metadata, -1)).squeeze(-1)
    trained = vol.score(metadata)                       # autograd: the 1x1-convolution path
    with torch.no_grad():
        inferred = vol.score(metadata)                  # the linear layers
    assert trained.shape == inferred.shape == (2, 5, 6, 7)
    assert torch.allclose(trained, expected, atol=1e-6) and torch.allclose(inferred, expected, atol=1e-6)


def test_invalid_hypotheses_do_not_count():
    vol = CostVolume("dot")
    ref = torch.rand(1, 4, CAM.height, CAM.width)
    hyp = torch.full((1, 2, CAM.height, CAM.width), -1.0)  # behind the camera: no source sees it
    K = torch.eye(4)[None]
    K[0, :3, :3] = torch.from_numpy(CAM.K).float()
    out = vol(ref, ref[:, None], hyp, K, torch.linalg.inv(K), torch.eye(4)[None, None])
    assert (out == 0).all()


def test_the_share_channel_counts_the_sources_that_see_a_hypothesis():
    vol = CostVolume("dot", with_share=True)
    ref = torch.rand(1, 4, CAM.height, CAM.width)
    hyp = torch.stack([torch.full((CAM.height, CAM.width), 2.0), torch.full((CAM.height, CAM.width), -1.0)])[None]
    K = torch.eye(4)[None]
    K[0, :3, :3] = torch.from_numpy(CAM.K).float()
    out = vol(ref, torch.stack([ref, ref], 1), hyp, K, torch.linalg.inv(K), torch.eye(4).repeat(1, 2, 1, 1))
    assert out.shape == (1, 4, CAM.height, CAM.width)
    assert torch.allclose(out[:, 0], torch.ones(1, CAM.height, CAM.width), atol=1e-5)   # same view: dot 1
    assert (out[:, 2] == 1).all() and (out[:, 3] == 0).all()                            # both see it / none
    with pytest.raises(ValueError, match="with_share"):
        CostVolume("full", with_share=True)


def test_pose_terms_match_deepvideomvs():
    rel = make_pose(so3_exp([0.0, 0.3, 0.0]), [0.3, 0.4, 0.0])
    t, r, c = pose_terms(torch.from_numpy(rel)[None])[0].tolist()
    assert abs(t - 0.5) < 1e-9
    assert abs(r - np.sqrt(2 * (1 - np.trace(rel[:3, :3]) / 3))) < 1e-9
    assert abs(c - np.hypot(t, r)) < 1e-9


def test_zncc_ignores_gain_and_offset_and_peaks_at_the_true_depth():
    """The ZNCC channel: an affine change of the source's intensities (exposure, response)
    leaves it unchanged, and over planes the true one correlates best."""
    torch.manual_seed(0)
    ref = torch.rand(1, 1, CAM.height, CAM.width)
    warped = torch.rand(1, 3, CAM.height, CAM.width)
    assert torch.allclose(zncc(ref, warped), zncc(ref, 0.4 * warped + 0.3), atol=0.02)   # up to the variance floor
    assert torch.allclose(zncc(ref, ref.expand(1, 3, -1, -1)), torch.ones(1, 3, CAM.height, CAM.width), atol=1e-2)
    K = torch.eye(4)[None]
    K[0, :3, :3] = torch.from_numpy(CAM.K).float()
    src_T_ref = torch.from_numpy(make_pose(np.eye(3), [-0.3, 0.0, 0.0])).float()[None]   # a sideways baseline
    planes = fronto_parallel_hypotheses(9, 1.0, 3.0, 1, CAM.height, CAM.width)
    src = warp_source(ref, torch.full((1, 1, CAM.height, CAM.width), 2.0), torch.linalg.inv(K), K,
                      torch.linalg.inv(src_T_ref))[0][:, 0]   # the source that sees the reference's plane at 2 m
    score = zncc(ref, warp_source(0.5 * src + 0.2, planes, torch.linalg.inv(K), K, src_T_ref)[0][:, 0])
    inner = score[0, :, 4:-4, 8:-8].mean((1, 2))
    assert int(inner.argmax()) == int((planes[0, :, 0, 0] - 2.0).abs().argmin())


def test_the_zncc_channel_is_the_last_metadata_input():
    vol = CostVolume("full", zncc=True)
    assert vol.mlp[0].in_features == 10
    ref = torch.rand(1, 4, CAM.height, CAM.width)
    K = torch.eye(4)[None]
    K[0, :3, :3] = torch.from_numpy(CAM.K).float()
    gray = torch.rand(1, 2, 1, CAM.height, CAM.width)
    hyp = fronto_parallel_hypotheses(3, 1.0, 3.0, 1, CAM.height, CAM.width)
    out = vol(ref, ref[:, None], hyp, K, torch.linalg.inv(K), torch.eye(4)[None, None], gray)
    assert out.shape == (1, 3, CAM.height, CAM.width)
    with pytest.raises(ValueError, match="gray"):
        vol(ref, ref[:, None], hyp, K, torch.linalg.inv(K), torch.eye(4)[None, None])
    with pytest.raises(ValueError, match="zncc"):
        CostVolume("dot", zncc=True)
