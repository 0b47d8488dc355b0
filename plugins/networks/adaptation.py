"""Self-supervised adaptation of the completion + SPA-MVSNet pair to an unlabelled recording.

What a user has on their own recording is images, the tracker's poses and the tracker's
sparse points, never dense depth. The loss uses only those:

- photometric reprojection (Monodepth2-style): each source image is warped into the reference
  with the predicted depth and the tracker's relative pose; per pixel the error
  ``0.85 (1 - SSIM) / 2 + 0.15 |I_ref - I_warp|`` is minimised over the sources, and pixels
  where an unwarped source already matches better (no parallax, static camera) are masked;
- the tracker's sparse points: ``|log D - log z|`` at the pixels they project to (metric
  scale, which the photometric term alone cannot fix);
- edge-aware smoothness of the mean-normalised inverse depth (small weight);
- with ``w_pseudo`` > 0, pseudo-labels: ``|log D - log P|`` where the photometric check
  (``refine=sweep``'s plane sweep around the network's own depth, before adapting) confirmed a
  depth ``P`` (the classical sweep teaches where it is sure; issue 24, lever 4).

The completion network is kept frozen by default (its prior and features are computed once
per window); batch-norm statistics stay frozen (one window per step).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from smapkit.core.geometry import backproject_torch, project_torch, resize_sparse_depth, sparse_depth_map
from smapkit.core.progress import Progress, track
from smapkit.core.types import KeyframeWindow
from smapkit_plugins.networks.inputs import K_tensor, image_tensor, working_size
from smapkit_plugins.networks.mvs import scale_intrinsics

log = logging.getLogger(__name__)


@dataclass
class AdaptOptions:
    """Knobs of :func:`adapt_networks` (``adapt.*`` on the command line of ``smapkit.adapt``)."""

    steps: int = 200
    lr: float = 2e-5
    max_sources: int = 3
    """Sources per step (fewer than at mapping time: cheaper CPU steps)."""
    w_photo: float = 1.0
    w_sparse: float = 0.5
    w_smooth: float = 1e-3
    w_pseudo: float = 0.0
    """Weight of the pseudo-labels from the photometric check's confirmed pixels (0: none)."""
    finetune_completion: bool = False
    seed: int = 0
    log_every: int = 20
    progress_interval_s: float = 10.0
    """Off a terminal, seconds between two progress lines (steps, loss, ETA)."""


def ssim_error(x_b3hw: torch.Tensor, y_b3hw: torch.Tensor) -> torch.Tensor:
    """``(1 - SSIM) / 2`` over 3x3 windows, per pixel and channel, (B, 3, H, W) in [0, 1]."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    pad = lambda t: F.pad(t, (1, 1, 1, 1), mode="reflect")  # noqa: E731
    mu_x, mu_y = F.avg_pool2d(pad(x_b3hw), 3, 1), F.avg_pool2d(pad(y_b3hw), 3, 1)
    var_x = F.avg_pool2d(pad(x_b3hw * x_b3hw), 3, 1) - mu_x ** 2
    var_y = F.avg_pool2d(pad(y_b3hw * y_b3hw), 3, 1) - mu_y ** 2
    cov = F.avg_pool2d(pad(x_b3hw * y_b3hw), 3, 1) - mu_x * mu_y
    ssim = ((2 * mu_x * mu_y + c1) * (2 * cov + c2)) / ((mu_x ** 2 + mu_y ** 2 + c1) * (var_x + var_y + c2))
    return ((1 - ssim) / 2).clamp(0, 1)


def photometric_error(x_b3hw: torch.Tensor, y_b3hw: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM + L1 mix, (B, 1, H, W)."""
    return (0.85 * ssim_error(x_b3hw, y_b3hw) + 0.15 * (x_b3hw - y_b3hw).abs()).mean(1, keepdim=True)


def warp_into_reference(src_b3hw: torch.Tensor, depth_b1hw: torch.Tensor, K_b44: torch.Tensor,
                        src_T_ref_b44: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The source image resampled at the projections of the reference's depth, and where
    those projections land inside the source in front of it: ((B, 3, H, W), (B, 1, H, W))."""
    b, _, h, w = depth_b1hw.shape
    points = backproject_torch(depth_b1hw, torch.linalg.inv(K_b44))
    uv, z = project_torch(src_T_ref_b44 @ points, K_b44)
    grid = torch.stack([(uv[:, 0] + 0.5) / w * 2 - 1, (uv[:, 1] + 0.5) / h * 2 - 1], -1).view(b, h, w, 2)
    warped = F.grid_sample(src_b3hw, grid, mode="bilinear", padding_mode="border", align_corners=False)
    valid = ((grid.abs() <= 1).all(-1) & (z.view(b, h, w) > 1e-3)).unsqueeze(1)
    return warped, valid


def self_supervised_loss(depth_b1hw: torch.Tensor, images_bv3hw: torch.Tensor, K_b44: torch.Tensor,
                         world_T_cam_bv44: torch.Tensor, sparse_b1hw: torch.Tensor,
                         options: AdaptOptions, pseudo_b1hw: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The adaptation loss of a predicted reference depth. ``images`` at the depth's size,
    ``K_b44`` at that size, poses camera-to-world relative to the reference, ``sparse`` and
    ``pseudo`` (the check's confirmed depth) metres (0 = none) at that size."""
    ref = images_bv3hw[:, 0]
    cam_T_world = torch.linalg.inv(world_T_cam_bv44)
    errors, identity = [], []
    for i in range(1, images_bv3hw.shape[1]):
        src = images_bv3hw[:, i]
        warped, valid = warp_into_reference(src, depth_b1hw, K_b44, cam_T_world[:, i] @ world_T_cam_bv44[:, 0])
        errors.append(torch.where(valid, photometric_error(ref, warped), torch.full_like(depth_b1hw, 1e3)))
        identity.append(photometric_error(ref, src))
    best, _ = torch.cat(errors, 1).min(1, keepdim=True)
    best_identity, _ = torch.cat(identity, 1).min(1, keepdim=True)
    mask = (best < best_identity) & (best < 1e2)
    photo = (best * mask).sum() / mask.sum().clamp(min=1)
    has_sparse = sparse_b1hw > 0
    sparse = ((depth_b1hw.clamp(min=1e-3).log() - sparse_b1hw.clamp(min=1e-3).log()).abs() * has_sparse).sum() \
        / has_sparse.sum().clamp(min=1)
    disp = 1.0 / depth_b1hw.clamp(min=1e-3)
    disp = disp / disp.mean((2, 3), keepdim=True)
    gx = (disp[..., :, 1:] - disp[..., :, :-1]).abs() * torch.exp(-(ref[..., :, 1:] - ref[..., :, :-1]).abs().mean(1, True))
    gy = (disp[..., 1:, :] - disp[..., :-1, :]).abs() * torch.exp(-(ref[..., 1:, :] - ref[..., :-1, :]).abs().mean(1, True))
    smooth = gx.mean() + gy.mean()
    loss = options.w_photo * photo + options.w_sparse * sparse + options.w_smooth * smooth
    out = {"photometric": photo.detach(), "sparse": sparse.detach(), "smooth": smooth.detach(),
           "masked_share": mask.float().mean().detach()}
    if pseudo_b1hw is not None:
        has_label = pseudo_b1hw > 0
        pseudo = ((depth_b1hw.clamp(min=1e-3).log() - pseudo_b1hw.clamp(min=1e-3).log()).abs() * has_label).sum() \
            / has_label.sum().clamp(min=1)
        loss = loss + options.w_pseudo * pseudo
        out["pseudo"] = pseudo.detach()
    return {"loss": loss, **out}


@dataclass
class _Sample:
    images: torch.Tensor        # (1, V, 3, H, W) at the working size
    K: torch.Tensor             # (1, 4, 4) at the working size
    poses: torch.Tensor         # (1, V, 4, 4) relative to the reference
    sparse: torch.Tensor        # (1, 1, H, W)
    images_half: torch.Tensor   # (1, V, 3, H/2, W/2): the loss runs at the MVS output's size
    sparse_half: torch.Tensor   # (1, 1, H/2, W/2)
    pseudo_half: torch.Tensor | None = None   # (1, 1, H/2, W/2): the check's confirmed depth, 0 = none


def window_sample(window: KeyframeWindow, height: int, width: int, max_sources: int,
                  pseudo: np.ndarray | None = None) -> _Sample:
    """Tensors of one window at the working size; sparse depth from the tracker's landmarks;
    ``pseudo`` an HxW pseudo-label of the reference at its camera's size (0 = none)."""
    ref = window.reference
    views = (ref,) + tuple(window.sources)[:max_sources]
    h, w = working_size(ref.camera, height, width)
    images = torch.stack([image_tensor(kf.image, h, w) for kf in views])[None]
    poses = torch.from_numpy(np.stack([np.asarray(kf.world_T_cam, np.float64) for kf in views]))
    rel = (torch.linalg.inv(poses[:1]) @ poses).float()[None]
    sparse = resize_sparse_depth(sparse_depth_map(ref.observations, ref.camera), h, w)
    half = F.interpolate(images.flatten(0, 1), size=(h // 2, w // 2), mode="area").view(1, len(views), 3, h // 2, w // 2)
    labels = None
    if pseudo is not None:
        labels = torch.from_numpy(resize_sparse_depth(np.asarray(pseudo, np.float32), h // 2, w // 2))[None, None]
    return _Sample(images, K_tensor(ref.camera, h, w)[None], rel, torch.from_numpy(sparse)[None, None], half,
                   torch.from_numpy(resize_sparse_depth(sparse, h // 2, w // 2))[None, None], labels)


def _completion_prior(completion, sample: _Sample, device) -> tuple:
    """``(depth (1, 1, H, W), decoder features)`` of the completion network on one window."""
    out = completion(sample.images[:, 0].to(device), sample.sparse.to(device))
    return out.depth_b1hw, list(out.features)


def _sample_loss(completion, mvs, sample: _Sample, options: AdaptOptions, device, prior=None) -> dict:
    """Loss terms of one window; ``prior`` = (depth, features) when the completer is frozen."""
    images, K, poses = (t.to(device) for t in (sample.images, sample.K, sample.poses))
    if prior is None:
        prior = _completion_prior(completion, sample, device)
    depth = mvs(images, K, poses, *prior).depth_b1hw                                # (1, 1, H/2, W/2)
    small, sparse_small = sample.images_half.to(device), sample.sparse_half.to(device)
    if depth.shape[-2:] != small.shape[-2:]:
        raise ValueError(f"adaptation: the MVS network predicts {tuple(depth.shape[-2:])}, expected half the "
                         f"working size {tuple(small.shape[-2:])}")
    pseudo = None if sample.pseudo_half is None or options.w_pseudo <= 0 else sample.pseudo_half.to(device)
    return self_supervised_loss(depth, small, scale_intrinsics(K, small.shape[-1] / images.shape[-1]), poses,
                                sparse_small, options, pseudo)


def mean_loss(completion, mvs, samples: list[_Sample], options: AdaptOptions, device) -> dict[str, float]:
    """Loss terms averaged over every window (no gradient): adaptation's before/after figure."""
    completion.eval()
    mvs.eval()
    totals: dict[str, float] = {}
    with torch.no_grad():
        for sample in track(samples, desc="adaptation loss", unit="window", interval_s=options.progress_interval_s):
            for k, v in _sample_loss(completion, mvs, sample, options, device).items():
                totals[k] = totals.get(k, 0.0) + float(v) / len(samples)
    return {k: round(v, 5) for k, v in totals.items()}


def adapt_networks(completion: torch.nn.Module, mvs: torch.nn.Module, windows: list[KeyframeWindow],
                   height: int, width: int, options: AdaptOptions, device: torch.device,
                   pseudo: list[np.ndarray] | None = None) -> dict:
    """Fine-tune ``mvs`` (and ``completion`` with ``options.finetune_completion``) in place on
    ``windows``; ``pseudo`` one pseudo-label per window (HxW metres, 0 = none) for
    ``options.w_pseudo``. Returns ``{"before": terms, "after": terms, "history": [...]}``: the loss
    over all windows before and after, and the logged steps."""
    if not windows:
        raise ValueError("adaptation needs at least one keyframe window with sources")
    if options.w_pseudo > 0 and (pseudo is None or len(pseudo) != len(windows)):
        raise ValueError("adaptation: w_pseudo > 0 needs one pseudo-label per window")
    samples = [window_sample(w, height, width, options.max_sources, None if pseudo is None else pseudo[i])
               for i, w in enumerate(windows)]
    before = mean_loss(completion, mvs, samples, options, device)
    params = list(mvs.parameters()) + (list(completion.parameters()) if options.finetune_completion else [])
    opt = torch.optim.Adam(params, lr=options.lr)  # both stay in eval mode (set by mean_loss):
    # frozen batch-norm statistics, one window per step
    priors: dict[int, tuple] = {}
    rng = np.random.default_rng(options.seed)
    history, t0 = [], time.perf_counter()
    progress = Progress(options.steps, "adapting", "step", options.progress_interval_s)
    for step in range(1, options.steps + 1):
        i = int(rng.integers(len(samples)))
        prior = None
        if not options.finetune_completion:
            if i not in priors:
                with torch.no_grad():
                    priors[i] = _completion_prior(completion, samples[i], device)
            prior = priors[i]
        terms = _sample_loss(completion, mvs, samples[i], options, device, prior)
        opt.zero_grad()
        terms["loss"].backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        progress.update(loss=float(terms["loss"].detach()))
        if step == 1 or step % options.log_every == 0 or step == options.steps:
            entry = {"step": step, "seconds": round(time.perf_counter() - t0, 1),
                     **{k: round(float(v.detach()), 5) for k, v in terms.items()}}
            history.append(entry)
            log.info("adapt step %d/%d: loss %.4f (photometric %.4f, sparse %.4f)", step, options.steps,
                     entry["loss"], entry["photometric"], entry["sparse"])
    progress.close()
    after = mean_loss(completion, mvs, samples, options, device)
    log.info("adaptation on %d windows: loss %.4f -> %.4f (photometric %.4f -> %.4f)", len(samples),
             before["loss"], after["loss"], before["photometric"], after["photometric"])
    return {"before": before, "after": after, "history": history}
