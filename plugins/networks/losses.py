"""Training losses of the completion network (paper eq. 1-3) and of the MVS networks
(SimpleRecon: multi-scale log-depth L1, gradient, normals and multi-view terms)."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from smapkit.core.geometry import backproject_torch, project_torch
from smapkit_plugins.networks.blocks import gray, unit_channels


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def edge_aware_smoothness(depth_b1hw: torch.Tensor, image_b3hw: torch.Tensor, mask_b1hw: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of ``exp(-|dI|) |dD|`` along u and v (paper eq. 3); ``mask`` limits it to valid pixels."""
    img = gray(image_b3hw)
    du_d = (depth_b1hw[..., :, 1:] - depth_b1hw[..., :, :-1]).abs()
    dv_d = (depth_b1hw[..., 1:, :] - depth_b1hw[..., :-1, :]).abs()
    wu = torch.exp(-(img[..., :, 1:] - img[..., :, :-1]).abs())
    wv = torch.exp(-(img[..., 1:, :] - img[..., :-1, :]).abs())
    if mask_b1hw is None:
        return (wu * du_d).mean() + (wv * dv_d).mean()
    mu = mask_b1hw[..., :, 1:] * mask_b1hw[..., :, :-1]
    mv = mask_b1hw[..., 1:, :] * mask_b1hw[..., :-1, :]
    return _masked_mean(wu * du_d, mu) + _masked_mean(wv * dv_d, mv)


def completion_loss(depth_b1hw: torch.Tensor, gt_b1hw: torch.Tensor, image_b3hw: torch.Tensor,
                    w_rec: float = 1.0, w_smooth: float = 1.0) -> dict[str, torch.Tensor]:
    """L1 reconstruction on valid ground truth + edge-aware smoothness, equal weights (paper)."""
    valid = (gt_b1hw > 0).to(depth_b1hw.dtype)
    rec = _masked_mean((depth_b1hw - gt_b1hw).abs(), valid)
    smooth = edge_aware_smoothness(depth_b1hw, image_b3hw)
    return {"loss": w_rec * rec + w_smooth * smooth, "l1": rec.detach(), "smooth": smooth.detach()}


def normals_from_depth(depth_b1hw: torch.Tensor, invK_b44: torch.Tensor) -> torch.Tensor:
    """Unit surface normals (B, 3, H, W) from the cross product of neighbouring 3D points."""
    b, _, h, w = depth_b1hw.shape
    pts = backproject_torch(depth_b1hw, invK_b44)[:, :3].view(b, 3, h, w)
    du = F.pad(pts[..., :, 1:] - pts[..., :, :-1], (0, 1, 0, 0), mode="replicate")
    dv = F.pad(pts[..., 1:, :] - pts[..., :-1, :], (0, 0, 0, 1), mode="replicate")
    return unit_channels(torch.cross(du, dv, dim=1))


def _log_grad(x_b1hw: torch.Tensor):
    return x_b1hw[..., :, 1:] - x_b1hw[..., :, :-1], x_b1hw[..., 1:, :] - x_b1hw[..., :-1, :]


def mvs_loss(depths: list, gt_b1hw: torch.Tensor, K_b44: torch.Tensor,
             src_depth_bs1hw: torch.Tensor | None = None, world_T_cam_bv44: torch.Tensor | None = None,
             w_grad: float = 1.0, w_normals: float = 1.0, w_multiview: float = 0.2) -> dict[str, torch.Tensor]:
    """SimpleRecon's loss on predictions at several scales (coarse to fine, metres).

    Every scale is upsampled (nearest) to the ground truth's size for the log-depth L1; the
    gradient (log depth, at 4 resolutions), normals and multi-view terms use the finest
    prediction upsampled bilinearly to that size.
    The multi-view term projects the predicted points into each source and compares their
    depth with the source's ground truth there (log L1), where both are valid.
    """
    valid = (gt_b1hw > 0).to(gt_b1hw.dtype)
    log_gt = torch.log(gt_b1hw.clamp(min=1e-3))
    l1 = 0.0
    for d in depths:
        up = F.interpolate(d, size=gt_b1hw.shape[-2:], mode="nearest") if d.shape[-2:] != gt_b1hw.shape[-2:] else d
        l1 = l1 + _masked_mean((torch.log(up.clamp(min=1e-3)) - log_gt).abs(), valid)
    l1 = l1 / len(depths)
    final = depths[-1]
    if final.shape[-2:] != gt_b1hw.shape[-2:]:
        final = F.interpolate(final, size=gt_b1hw.shape[-2:], mode="bilinear", align_corners=False)
    log_pred = torch.log(final.clamp(min=1e-3))
    grad = 0.0
    for level in range(4):
        lp, lg, m = log_pred, log_gt, valid
        if level:
            f = 2 ** level
            lp = F.avg_pool2d(log_pred * valid, f) / F.avg_pool2d(valid, f).clamp(min=1e-6)
            lg = F.avg_pool2d(log_gt * valid, f) / F.avg_pool2d(valid, f).clamp(min=1e-6)
            m = (F.avg_pool2d(valid, f) > 0.999).to(valid.dtype)
        (pu, pv), (gu, gv) = _log_grad(lp), _log_grad(lg)
        mu, mv = m[..., :, 1:] * m[..., :, :-1], m[..., 1:, :] * m[..., :-1, :]
        grad = grad + _masked_mean((pu - gu).abs(), mu) + _masked_mean((pv - gv).abs(), mv)
    grad = grad / 4
    invK = torch.linalg.inv(K_b44)
    cos = (normals_from_depth(final, invK) * normals_from_depth(gt_b1hw.clamp(min=1e-3), invK)).sum(1, keepdim=True)
    eroded = -F.max_pool2d(-valid, 3, 1, 1)
    normals = _masked_mean(0.5 * (1 - cos), eroded)
    out = {"l1_log": l1.detach(), "grad": grad.detach(), "normals": normals.detach()}
    loss = l1 + w_grad * grad + w_normals * normals
    if w_multiview > 0 and src_depth_bs1hw is not None and world_T_cam_bv44 is not None:
        mv = multiview_depth_loss(final, src_depth_bs1hw, K_b44, world_T_cam_bv44)
        out["multiview"] = mv.detach()
        loss = loss + w_multiview * mv
    out["loss"] = loss
    return out


def multiview_depth_loss(depth_b1hw: torch.Tensor, src_depth_bs1hw: torch.Tensor, K_b44: torch.Tensor,
                         world_T_cam_bv44: torch.Tensor) -> torch.Tensor:
    """Log-L1 between the predicted points' depth in each source and that source's GT depth."""
    b, s, _, h, w = src_depth_bs1hw.shape
    invK = torch.linalg.inv(K_b44)
    pts = backproject_torch(depth_b1hw, invK)                                       # (B, 4, h*w)
    total, count = depth_b1hw.new_zeros(()), depth_b1hw.new_zeros(())
    for i in range(s):
        src_T_ref = torch.linalg.inv(world_T_cam_bv44[:, i + 1]) @ world_T_cam_bv44[:, 0]
        uv, z = project_torch(src_T_ref @ pts, K_b44)
        grid = torch.stack([(uv[:, 0] + 0.5) / w * 2 - 1, (uv[:, 1] + 0.5) / h * 2 - 1], -1).view(b, h, w, 2)
        gt_src = F.grid_sample(src_depth_bs1hw[:, i], grid, mode="nearest", padding_mode="zeros", align_corners=False)
        z = z.view(b, 1, h, w)
        ok = ((gt_src > 0) & (z > 1e-3) & (grid.abs() <= 1).all(-1).unsqueeze(1)).to(z.dtype)
        err = (torch.log(z.clamp(min=1e-3)) - torch.log(gt_src.clamp(min=1e-3))).abs()
        ok = ok * (err < 0.2).to(z.dtype)  # occlusions: the source sees another surface there
        total = total + (err * ok).sum()
        count = count + ok.sum()
    return total / count.clamp(min=1.0)
