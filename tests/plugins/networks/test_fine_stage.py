"""The fine matching stage: its volume peaks at the true depth, it starts as the identity, it
learns on a real tuple, and a coarse network trains it alone."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from smapkit.core.geometry import invert_pose, make_pose, so3_exp
from smapkit.core.types import PinholeCamera
from smapkit_plugins.networks.blocks import normalise_rgb
from smapkit_plugins.networks.fine_stage import FineStage
from smapkit_plugins.networks.mvs import MVSNet, scale_intrinsics

from .conftest import small_mvs

CAM = PinholeCamera(64, 48, 50.0, 50.0, 31.5, 23.5)


def _plane_pair(depth: float = 2.0):
    """A textured fronto-parallel plane at ``depth`` seen from a reference and a source 0.3 m to
    the side: (stem (1, 2, 3, h, w) images, K (1, 4, 4), src_T_ref (1, 1, 4, 4))."""
    rng = np.random.default_rng(0)
    texture = torch.from_numpy(rng.random((3, 24, 64))).float()   # 6 cm texels, ~1.5 px at 2 m
    world_T_src = make_pose(so3_exp([0.0, 0.0, 0.0]), [0.3, 0.0, 0.0])
    src_T_ref = torch.from_numpy(invert_pose(world_T_src)).float()[None, None]
    # the plane's texture coordinate of a pixel is its X on the plane: u -> X = (u - cx) d / fx
    u = torch.arange(CAM.width, dtype=torch.float32)
    v = torch.arange(CAM.height, dtype=torch.float32)
    views = []
    for shift in (0.0, 0.3):
        x = (u - CAM.cx) * depth / CAM.fx + shift           # metres along the plane
        y = (v - CAM.cy) * depth / CAM.fy
        gx = (x / 2.0).view(1, -1).expand(CAM.height, -1)   # the texture spans +-2 m by +-0.75 m
        gy = (y / 0.75).view(-1, 1).expand(-1, CAM.width)
        grid = torch.stack([gx, gy], -1)[None]
        views.append(torch.nn.functional.grid_sample(texture[None], grid, align_corners=False)[0])
    K = torch.eye(4)[None]
    K[0, :3, :3] = torch.from_numpy(CAM.K).float()
    return torch.stack(views)[None], K, src_T_ref


def test_the_volume_peaks_at_the_true_depth_when_the_guess_is_off():
    torch.manual_seed(0)
    stage = FineStage(stem_channels=3, decoder_channels=4, hypotheses=11, spacing=0.1).eval()
    stem, K, src_T_ref = _plane_pair(2.0)
    guess = torch.full((1, 1, CAM.height, CAM.width), 2.0 * np.exp(0.3))   # 3 hypotheses too deep
    with torch.no_grad():
        volume = stage.cost(stem, guess, K, src_T_ref)
    dots = volume[0, :11, 8:-8, 16:-16]          # away from the borders, where the source sees the plane
    best = dots.argmax(0)
    assert (best == 5 - 3).float().mean() > 0.6           # untrained features: most pixels exact
    assert ((best - 2).abs() <= 1).float().mean() > 0.95   # and nearly all within one hypothesis


def test_an_untrained_stage_returns_the_coarse_depth():
    stage = FineStage(stem_channels=3, decoder_channels=4).eval()
    stem, K, src_T_ref = _plane_pair()
    coarse = torch.rand(1, 1, CAM.height, CAM.width) + 1.0
    with torch.no_grad():
        out = stage(stem, coarse, torch.rand(1, 4, CAM.height, CAM.width), K, src_T_ref)
    assert torch.allclose(out, coarse, atol=1e-6)


def test_bad_hypotheses_are_refused():
    with pytest.raises(ValueError, match="hypotheses"):
        FineStage(3, 4, hypotheses=1)


def test_the_stage_learns_the_depth_of_a_real_tuple_better_than_the_coarse_guess(batch):
    """On one real rendered tuple, a frozen coarse guess 6 % off, too deep or too shallow in
    random 8x8 blocks (no constant shift fixes it): training the stage alone brings the
    half-resolution depth closer to the ground truth than the guess."""
    torch.manual_seed(0)
    net = MVSNet(small_mvs(fine_hypotheses=12, fine_spacing=0.02)).eval()
    b, v = batch["images"].shape[:2]
    with torch.no_grad():
        x = batch["images"].reshape(b * v, *batch["images"].shape[2:])
        stem = net.matching[0](normalise_rgb(x))
    stem = stem.view(b, v, *stem.shape[1:])
    h, w = stem.shape[-2:]
    gt = torch.nn.functional.interpolate(batch["depth"][:, 0], size=(h, w), mode="nearest")
    signs = torch.randint(0, 2, (b, 1, (h + 7) // 8, (w + 7) // 8)).float() * 2 - 1
    signs = torch.nn.functional.interpolate(signs, scale_factor=8, mode="nearest")[..., :h, :w]
    coarse = torch.where(gt > 0, gt * torch.exp(0.06 * signs), torch.full_like(gt, 2.0))
    K2 = scale_intrinsics(batch["K"], 0.5)
    cam_T_world = torch.linalg.inv(batch["world_T_cam"])
    src_T_ref = cam_T_world[:, 1:] @ batch["world_T_cam"][:, :1]
    decoded = torch.zeros(b, 8, h, w)
    stage = net.fine
    steps = 80
    opt = torch.optim.Adam(stage.parameters(), lr=3e-3)
    decay = torch.optim.lr_scheduler.LinearLR(opt, 1.0, 0.0, total_iters=steps)   # no end-of-run bounce
    valid = gt > 0

    def err() -> float:
        stage.eval()
        with torch.no_grad():
            d = stage(stem, coarse, decoded, K2, src_T_ref)
        return float(((d - gt).abs() / gt.clamp(min=1e-3))[valid].mean())

    before = err()
    for _ in range(steps):
        stage.train()
        opt.zero_grad()
        d = stage(stem, coarse, decoded, K2, src_T_ref)
        (torch.log(d) - torch.log(gt.clamp(min=1e-3)))[valid].abs().mean().backward()
        opt.step()
        decay.step()
    assert before == pytest.approx(0.06, abs=0.003)
    assert err() < 0.5 * before


def test_a_frozen_coarse_network_gives_gradient_only_to_the_fine_stage(batch):
    net = MVSNet(small_mvs(fine_hypotheses=6))
    net.freeze_coarse = True
    out = net(batch["images"], batch["K"], batch["world_T_cam"])
    assert len(out.depths) == 5 and out.depths[-1].shape == out.depths[-2].shape
    out.depths[-1].mean().backward()
    fine = {id(p) for p in net.fine.parameters()}
    for p in net.parameters():
        got = p.grad is not None and p.grad.abs().sum() > 0
        if id(p) not in fine:
            assert not got
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.fine.parameters())


def test_a_full_size_stage_starts_as_the_upsampled_coarse_depth_and_its_residual_is_bounded():
    """``full_size``: the output has the images' size; untrained it is the coarse depth
    upsampled in log depth; a residual of any size moves the depth at most one step."""
    torch.manual_seed(0)
    stage = FineStage(stem_channels=5, decoder_channels=6, hypotheses=6, spacing=0.03, full_size=True,
                      residual=True, sources=1).eval()
    images = torch.rand(1, 3, 3, 16, 24)          # 2 sources given, the stage matches against 1
    stem, decoded = torch.rand(1, 3, 5, 8, 12), torch.rand(1, 6, 8, 12)
    coarse = torch.rand(1, 1, 8, 12) + 1.0
    K = torch.eye(4)[None]
    K[0, 0, 0] = K[0, 1, 1] = 20.0
    K[0, 0, 2], K[0, 1, 2] = 11.5, 7.5
    src_T_ref = torch.eye(4).repeat(1, 2, 1, 1)
    src_T_ref[0, :, 0, 3] = 0.1
    upsampled = torch.nn.functional.interpolate(coarse.log(), size=(16, 24), mode="bilinear",
                                                align_corners=False).exp()
    with torch.no_grad():
        out = stage(stem, coarse, decoded, K, src_T_ref, images)
        assert out.shape == (1, 1, 16, 24) and torch.allclose(out, upsampled, atol=1e-5)
        assert stage.cost(stem, upsampled, K, src_T_ref, images).shape == (1, 12, 16, 24)
        stage.refine[-1].bias.fill_(50.0)      # every logit huge: softmax flat, residual tanh -> 1
        out = stage(stem, coarse, decoded, K, src_T_ref, images)
    step = torch.log(out / upsampled)
    assert torch.allclose(step, torch.full_like(step, 0.03), atol=1e-4)   # expectation 0, residual +1 step


def test_a_full_size_fine_stage_gives_the_network_a_full_size_depth(batch):
    net = MVSNet(small_mvs(fine_hypotheses=4, fine_stride=1, fine_residual=True, fine_sources=2)).eval()
    with torch.no_grad():
        out = net(batch["images"], batch["K"], batch["world_T_cam"])
    assert out.depths[-1].shape[-2:] == batch["images"].shape[-2:]
    assert out.depths[-2].shape[-1] * 2 == out.depths[-1].shape[-1]
    with pytest.raises(ValueError, match="fine_stride"):
        MVSNet(small_mvs(fine_hypotheses=4, fine_stride=4))
