"""``mvs=planesweep``: classical, untrained plane-sweep stereo (the "traditional" baseline).

For every depth hypothesis of the reference pixels, each source image is warped into the
reference (``x_src ~ d * K_src R K_ref^-1 x_ref + K_src t``, the fronto-parallel plane
homography, sampled with ``grid_sample``) and compared with a windowed zero-mean normalised
cross-correlation (ZNCC, box filters). Per pixel and plane the costs ``1 - ZNCC`` of the
``top_k`` best sources are averaged (robust to occlusion; a missing view counts as ZNCC 0),
the winner takes all, and a parabola through the winner and its two neighbours refines the
depth between planes. With ``refine_planes`` a second, finer sweep of that many planes spans
one coarse plane step either side of each pixel's coarse depth; its parabola gives the depth,
and the lower of the two winning costs the confidence. Measured (``benchmarks/results/knobs_check.md``):
8 + 5 planes confirm more pixels than 24 uniform ones (mesh recall up, precision kept) at the
cost of 13; per pixel they are not more precise than 13 uniform planes (neighbouring pixels'
fine planes differ, which the ZNCC window does not assume; a window-averaged centre was
tried and lowered mesh precision).

Filters (a filtered pixel gets depth 0 and confidence 0):
  * texture: the reference window's intensity std must reach ``min_texture``;
  * confidence: ``clamp(1 - c1, 0, 1) * (1 - c1 / c2)`` with ``c1`` the winning cost and
    ``c2`` the cost of the best *other* local minimum of the cost curve (peak ratio), must
    reach ``min_confidence``; a winner on the first or last plane is dropped;
  * ``consistency="views"``: at least ``min_views`` sources must, on their own, reach a ZNCC
    of ``view_score`` at the final depth (photometric multi-view agreement);
  * ``consistency="fb"``: the views check, plus a forward-backward check: the source that
    agrees best is swept as a reference itself (against the reference and the other
    sources), and a reference depth is kept only where the source's depth at its
    projection matches the projected depth within ``fb_tolerance`` (relative). Costs about
    twice the time.

With ``use_prior`` and a :class:`~smapkit.core.types.DepthPrior`, pixels with a prior search a
narrow band ``prior * (1 + prior_band)^[-1, 1]`` (``num_planes`` planes) instead of the full
range. The ZNCC window assumes neighbouring pixels test similar depths, so the prior should
be smooth (a completion network's is); pixels without a prior (0) sweep the full range.

Speed (2-core CPU, 256x192, 7 sources, 64 planes): about 0.3 s per keyframe; the cost is
linear in sources x planes x pixels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from smapkit.core.geometry import backproject_torch, invert_pose, project_torch
from smapkit.core.interfaces import MVSNet, PluginSpec
from smapkit.core.types import DepthPrediction, DepthPrior, Keyframe, KeyframeWindow

_SPACINGS = ("log", "inverse")
_CONSISTENCY = ("none", "views", "fb")


@dataclass
class PlaneSweepConfig:
    """Plane-sweep stereo settings."""

    width: int = 256                 # working resolution; depth is upsampled back to the reference size
    height: int = 192
    num_planes: int = 64             # depth hypotheses per pixel
    min_depth: float = 0.25          # metres, first plane
    max_depth: float = 5.0           # metres, last plane
    spacing: str = "log"             # plane spacing: "log" (as SimpleRecon) or "inverse" (uniform disparity)
    window: int = 5                  # odd ZNCC window size in working-resolution pixels
    cost: str = "zncc"               # matching cost; windowed ZNCC is the one implemented
    max_sources: int = 7             # the first this many sources of the window are used
    top_k: int = 3                   # sources averaged per pixel and plane (the best ones)
    min_texture: float = 0.01        # reference window intensity std (intensities in [0, 1])
    min_confidence: float = 0.25     # peak-ratio confidence threshold in [0, 1]
    consistency: str = "views"       # "none", "views" or "fb" (views + forward-backward)
    min_views: int = 2               # sources that must match at the final depth on their own ...
    view_score: float = 0.5          # ... with at least this ZNCC
    fb_tolerance: float = 0.05       # relative depth tolerance of the forward-backward check
    use_prior: bool = False          # sweep a narrow band around the prior's depth where it has one
    prior_band: float = 0.25         # band half-width as a ratio: prior * (1 + band)^[-1, 1]
    refine_planes: int = 0           # a finer second sweep of this many planes between the winner's neighbours (0: none)
    chunk_planes: int = 1            # planes processed together (small = cache-friendly on CPU; raise on GPU)
    device: str = "cpu"


@dataclass
class _View:
    """A keyframe at the working resolution: gray image (1, 1, h, w), K (3, 3), pose (4, 4)."""

    image_11hw: torch.Tensor
    K_33: torch.Tensor
    world_T_cam: np.ndarray


@dataclass
class _Sweep:
    """Result of one sweep at the working resolution (all (h, w) unless noted)."""

    depth_hw: torch.Tensor       # 0 where filtered
    confidence_hw: torch.Tensor  # 0 where filtered
    agree_shw: torch.Tensor      # bool, per source: ZNCC at the final depth >= view_score


@dataclass
class _Pairs:
    """A reference and its sources prepared for warping (n = h * w reference pixels).

    A source pixel in grid_sample's [-1, 1] coordinates is ``(x / z, y / z)`` with
    ``(x, y, z) = A * d + b`` for reference depth ``d``, i.e. ``K_s (R K_r^-1 x_ref d + t)``.
    """

    A_s31n: torch.Tensor
    b_s311: torch.Tensor
    src_s2hw: torch.Tensor   # centred gray images and a ones channel (zero-padded: inside mask)
    r_11hw: torch.Tensor     # centred reference image
    mu_r_hw: torch.Tensor    # reference window mean and variance
    var_r_hw: torch.Tensor
    n_hw: torch.Tensor       # pixels per window (fewer at the border)


def to_gray(image: np.ndarray) -> np.ndarray:
    """HxW or HxWx3 image (uint8, or float in [0, 1]) -> HxW float32 in [0, 1]."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    elif img.ndim != 2:
        raise ValueError(f"planesweep: image of shape {img.shape}; expected HxW gray or HxWx3 RGB")
    img = img.astype(np.float32)
    return img / 255.0 if np.issubdtype(np.asarray(image).dtype, np.integer) else img


def box_sum(x_bchw: torch.Tensor, size: int) -> torch.Tensor:
    """Sum over the ``size`` x ``size`` window around each pixel (odd ``size`` <= the image
    size; zeros outside the image). Separable shifted sums."""
    p = size // 2
    return _sum_offsets(_sum_offsets(x_bchw, p, -1), p, -2)


def _sum_offsets(x: torch.Tensor, p: int, dim: int) -> torch.Tensor:
    """``out[j] = sum(x[j - p .. j + p])`` along ``dim``, zeros beyond the ends (p >= 1)."""
    n = x.shape[dim]
    out = torch.empty_like(x)
    torch.add(x.narrow(dim, 1, n - 1), x.narrow(dim, 0, n - 1), out=out.narrow(dim, 1, n - 1))
    out.narrow(dim, 0, 1).copy_(x.narrow(dim, 0, 1))
    out.narrow(dim, 0, n - 1).add_(x.narrow(dim, 1, n - 1))
    for i in range(2, p + 1):
        out.narrow(dim, i, n - i).add_(x.narrow(dim, 0, n - i))
        out.narrow(dim, 0, n - i).add_(x.narrow(dim, i, n - i))
    return out


def window_count(h: int, w: int, size: int, device=None) -> torch.Tensor:
    """(h, w) number of pixels inside the image in each ``size`` x ``size`` window."""
    p = size // 2

    def count(n: int) -> torch.Tensor:
        j = torch.arange(n, device=device)
        return (j.clamp(max=p) + (n - 1 - j).clamp(max=p) + 1).float()
    return count(h)[:, None] * count(w)[None, :]


def top_k_mean(x_s___: torch.Tensor, k: int) -> torch.Tensor:
    """Mean of the ``k`` largest values along dim 0 (``k`` <= its size); a running insertion,
    much faster than ``topk`` on CPU for a handful of sources."""
    top: list[torch.Tensor] = []  # top[0] >= top[1] >= ...
    for x in x_s___:
        for j in range(len(top)):
            if j == k - 1:
                top[j] = torch.maximum(top[j], x)
            else:
                top[j], x = torch.maximum(top[j], x), torch.minimum(top[j], x)
        if len(top) < k:
            top.append(x)
    return sum(top[1:], top[0]) / k


class PlaneSweep(MVSNet):
    """Plane-sweep stereo over a :class:`KeyframeWindow`; see the module docstring."""
    concurrent = True   # no state changes per call (pipeline.depth_workers)

    def __init__(self, config: PlaneSweepConfig | None = None) -> None:
        self.config = c = config or PlaneSweepConfig()
        problems = []
        if c.spacing not in _SPACINGS:
            problems.append(f"spacing={c.spacing!r} (choose one of {_SPACINGS})")
        if c.consistency not in _CONSISTENCY:
            problems.append(f"consistency={c.consistency!r} (choose one of {_CONSISTENCY})")
        if c.cost != "zncc":
            problems.append(f"cost={c.cost!r} (only 'zncc' is implemented)")
        if c.window < 3 or c.window % 2 == 0:
            problems.append(f"window={c.window} (use an odd size >= 3)")
        if not 0 < c.min_depth < c.max_depth:
            problems.append(f"min_depth={c.min_depth}, max_depth={c.max_depth} (need 0 < min < max)")
        if c.num_planes < 3 or c.width < c.window or c.height < c.window:
            problems.append("num_planes must be >= 3 and width/height >= window")
        if c.refine_planes != 0 and c.refine_planes < 3:
            problems.append(f"refine_planes={c.refine_planes} (use 0 for none, or >= 3)")
        if c.max_sources < 1 or c.top_k < 1 or c.chunk_planes < 1 or c.prior_band <= 0:
            problems.append("max_sources, top_k, chunk_planes and prior_band must be positive")
        if problems:
            raise ValueError("planesweep config: " + "; ".join(problems))
        self.device = torch.device(c.device)

    # ----------------------------------------------------------------------------- public
    def predict(self, window: KeyframeWindow, prior: DepthPrior | None = None) -> DepthPrediction:
        """Depth (HxW float32, 0 = filtered) and confidence (HxW in [0, 1]) of the reference."""
        c = self.config
        ref_kf = window.reference
        src_kfs = tuple(window.sources)[: c.max_sources]
        if not src_kfs:
            raise ValueError("planesweep: the window has no source keyframes; pass at least one")
        ref = self._view(ref_kf)
        srcs = [self._view(kf) for kf in src_kfs]

        lo_hw, hi_hw = self._search_range(prior, ref_kf)
        with torch.no_grad():
            sweep = self._sweep(ref, srcs, lo_hw, hi_hw)
            depth_hw, conf_hw = sweep.depth_hw, sweep.confidence_hw
            if c.consistency == "fb" and bool((depth_hw > 0).any()):
                keep_hw = self._forward_backward(ref, srcs, sweep)
                depth_hw = torch.where(keep_hw, depth_hw, torch.zeros_like(depth_hw))
                conf_hw = torch.where(keep_hw, conf_hw, torch.zeros_like(conf_hw))
            size = (ref_kf.camera.height, ref_kf.camera.width)
            depth = F.interpolate(depth_hw[None, None], size=size, mode="nearest-exact")[0, 0]
            conf = F.interpolate(conf_hw[None, None], size=size, mode="nearest-exact")[0, 0]
        return DepthPrediction(depth=depth.cpu().numpy().astype(np.float32),
                               confidence=conf.clamp(0, 1).cpu().numpy().astype(np.float32))

    # ---------------------------------------------------------------------------- helpers
    def _view(self, kf: Keyframe) -> _View:
        c = self.config
        gray = to_gray(kf.image)
        if gray.shape != (kf.camera.height, kf.camera.width):
            raise ValueError(f"planesweep: keyframe {kf.keyframe_id} image is {gray.shape[1]}x{gray.shape[0]} "
                             f"but its camera is {kf.camera.width}x{kf.camera.height}")
        img = torch.from_numpy(gray).to(self.device)[None, None]
        img = F.interpolate(img, size=(c.height, c.width), mode="bilinear", align_corners=False,
                            antialias=True)
        K = torch.tensor(kf.camera.scaled(c.width, c.height).K, dtype=torch.float32, device=self.device)
        return _View(img, K, np.asarray(kf.world_T_cam, np.float64))

    def _coord(self, depth: torch.Tensor) -> torch.Tensor:
        """Depth -> the coordinate planes are uniform in (log depth or inverse depth)."""
        return depth.log() if self.config.spacing == "log" else 1.0 / depth

    def _depth(self, coord: torch.Tensor) -> torch.Tensor:
        return coord.exp() if self.config.spacing == "log" else 1.0 / coord

    def _search_range(self, prior: DepthPrior | None, ref_kf: Keyframe) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-pixel search range (h, w) each, as depth-coordinates of the first and last plane."""
        c = self.config
        dmin = torch.full((c.height, c.width), c.min_depth, device=self.device)
        dmax = torch.full_like(dmin, c.max_depth)
        if c.use_prior and prior is not None:
            p = np.asarray(prior.depth, np.float32)
            if p.shape != (ref_kf.camera.height, ref_kf.camera.width):
                raise ValueError(f"planesweep: prior depth is {p.shape[1]}x{p.shape[0]}, expected the "
                                 f"reference size {ref_kf.camera.width}x{ref_kf.camera.height}")
            p_hw = F.interpolate(torch.from_numpy(p).to(self.device)[None, None], size=(c.height, c.width),
                                 mode="nearest-exact")[0, 0]
            has = (p_hw > 0) & torch.isfinite(p_hw)
            band = 1.0 + c.prior_band
            lo = (p_hw / band).clamp(c.min_depth, c.max_depth)
            hi = (p_hw * band).clamp(c.min_depth, c.max_depth)
            has &= hi > lo * 1.001
            dmin = torch.where(has, lo, dmin)
            dmax = torch.where(has, hi, dmax)
        return self._coord(dmin), self._coord(dmax)

    def _pairs(self, ref: _View, srcs: list[_View]) -> _Pairs:
        c = self.config
        h, w, dev = c.height, c.width, self.device
        r_11hw = ref.image_11hw - 0.5  # centred: less cancellation in E[x^2] - E[x]^2
        n_hw = window_count(h, w, c.window, dev)  # windows cut by the border use the pixels inside
        stats = box_sum(torch.cat([r_11hw, r_11hw * r_11hw], 1), c.window) / n_hw
        mu_r_hw, var_r_hw = stats[0, 0], (stats[0, 1] - stats[0, 0] ** 2).clamp(min=0)

        invK = torch.eye(4, device=dev)
        invK[:3, :3] = torch.linalg.inv(ref.K_33)
        rays_3n = backproject_torch(torch.ones(1, 1, h, w, device=dev), invK[None])[0, :3]
        # pixel -> grid_sample coordinates (align_corners=True: -1 and 1 are the border pixel centres)
        to_grid = torch.tensor([[2.0 / (w - 1), 0, -1], [0, 2.0 / (h - 1), -1], [0, 0, 1]], device=dev)
        A_s3n, b_s3 = [], []
        for s in srcs:
            src_T_ref = torch.tensor(invert_pose(s.world_T_cam) @ ref.world_T_cam, dtype=torch.float32,
                                     device=dev)
            A_s3n.append(to_grid @ s.K_33 @ src_T_ref[:3, :3] @ rays_3n)
            b_s3.append(to_grid @ s.K_33 @ src_T_ref[:3, 3])
        src_s2hw = torch.cat([torch.cat([s.image_11hw - 0.5, torch.ones_like(s.image_11hw)], 1) for s in srcs])
        return _Pairs(torch.stack(A_s3n)[:, :, None], torch.stack(b_s3)[:, :, None, None], src_s2hw, r_11hw,
                      mu_r_hw, var_r_hw, n_hw)

    def _zncc(self, pairs: _Pairs, depth_dn: torch.Tensor) -> torch.Tensor:
        """ZNCC (S, D, h, w) of every source warped at reference depths (D, h*w); 0 where the
        pixel falls outside a source (or behind it)."""
        c = self.config
        h, w = c.height, c.width
        n_src, nd = pairs.A_s31n.shape[0], depth_dn.shape[0]
        x_s3dn = torch.addcmul(pairs.b_s311, pairs.A_s31n, depth_dn[None, None])
        inv_z_sdn = x_s3dn[:, 2].clamp_(min=1e-6).reciprocal_()  # behind the camera -> far outside
        grid_sdn2 = torch.empty(n_src, nd, h * w, 2, device=self.device)
        torch.mul(x_s3dn[:, 0], inv_z_sdn, out=grid_sdn2[..., 0])
        torch.mul(x_s3dn[:, 1], inv_z_sdn, out=grid_sdn2[..., 1])
        warped = F.grid_sample(pairs.src_s2hw, grid_sdn2.reshape(n_src, nd * h, w, 2), mode="bilinear",
                               padding_mode="zeros", align_corners=True)
        outside_sdhw = (warped[:, 1] < 0.999).reshape(n_src, nd, h, w)
        stack = torch.empty(n_src * nd, 3, h, w, device=self.device)
        stack[:, 0] = warped[:, 0].reshape(n_src * nd, h, w)
        s_b1hw = stack[:, :1]
        torch.mul(s_b1hw, s_b1hw, out=stack[:, 1:2])
        torch.mul(s_b1hw, pairs.r_11hw, out=stack[:, 2:3])
        # From window sums S1 = sum s, S2 = sum s^2, S12 = sum r s over n pixels:
        # ZNCC = (S12 - mu_r S1) / sqrt(var_r (n S2 - S1^2)).
        m = box_sum(stack, c.window)
        s1, s2, ncc = m[:, 0], m[:, 1], m[:, 2]
        den = s2.mul_(pairs.n_hw).addcmul_(s1, s1, value=-1).mul_(pairs.var_r_hw).clamp_(min=1e-12).rsqrt_()
        ncc.addcmul_(pairs.mu_r_hw, s1, value=-1).mul_(den).clamp_(-1, 1)
        return ncc.reshape(n_src, nd, h, w).masked_fill_(outside_sdhw, 0.0)

    def _sweep(self, ref: _View, srcs: list[_View], lo_hw: torch.Tensor, hi_hw: torch.Tensor) -> _Sweep:
        """Sweep ``ref`` against ``srcs`` over planes spaced uniformly from ``lo_hw`` to ``hi_hw``
        (per-pixel plane coordinates, see :meth:`_coord`)."""
        c = self.config
        h, w, n_planes, n_src = c.height, c.width, c.num_planes, len(srcs)
        pairs = self._pairs(ref, srcs)
        plane_depth = lambda frac_hw: self._depth(lo_hw + (hi_hw - lo_hw) * frac_hw)  # noqa: E731

        cost_dhw = self._costs(pairs, plane_depth, torch.linspace(0, 1, n_planes, device=self.device)[:, None, None],
                               n_src)

        # Winner-take-all and a parabola through the winner and its neighbours.
        c1_hw, i_hw = cost_dhw.min(dim=0)
        interior = (i_hw > 0) & (i_hw < n_planes - 1)
        depth_hw = self._parabola(cost_dhw, i_hw, plane_depth, n_planes)
        if c.refine_planes:  # coarse to fine: a finer sweep one coarse step either side
            step = (hi_hw - lo_hw) / (n_planes - 1)
            fine_lo = self._coord(depth_hw) - step   # each pixel's own coarse depth
            fine_depth = lambda frac_hw: self._depth(fine_lo + 2 * step * frac_hw)  # noqa: E731
            fine_cost = self._costs(pairs, fine_depth, torch.linspace(0, 1, c.refine_planes,
                                                                      device=self.device)[:, None, None], n_src)
            fine_c1_hw, fine_i = fine_cost.min(dim=0)   # not argmin: 6x slower over dim 0 on CPU
            depth_hw = self._parabola(fine_cost, fine_i, fine_depth, c.refine_planes)
            c1_hw = torch.minimum(c1_hw, fine_c1_hw)

        # Peak ratio against the best other local minimum of the cost curve.
        padded = F.pad(cost_dhw[None, None], (0, 0, 0, 0, 1, 1), value=float("inf"))[0, 0]
        local_min = (cost_dhw <= padded[:-2]) & (cost_dhw <= padded[2:])
        local_min.scatter_(0, i_hw[None], False)
        c2_hw = torch.where(local_min, cost_dhw, torch.full_like(cost_dhw, 2.0)).min(dim=0).values
        conf_hw = (1.0 - c1_hw).clamp(0, 1) * (1.0 - c1_hw / c2_hw.clamp(min=1e-6)).clamp(0, 1)

        # Multi-view agreement: each source's own ZNCC at the final depth.
        agree_shw = self._zncc(pairs, depth_hw.reshape(1, -1))[:, 0] >= c.view_score
        valid = interior & (pairs.var_r_hw.sqrt() >= c.min_texture) & (conf_hw >= c.min_confidence)
        if c.consistency in ("views", "fb"):
            valid &= agree_shw.sum(0) >= min(c.min_views, n_src)
        zeros = torch.zeros_like(depth_hw)
        return _Sweep(torch.where(valid, depth_hw, zeros), torch.where(valid, conf_hw, zeros), agree_shw)

    def _costs(self, pairs: _Pairs, plane_depth, steps_d11: torch.Tensor, n_src: int) -> torch.Tensor:
        """Matching cost (D, h, w): 1 - the mean ZNCC of the top_k sources (a missing view
        scores 0) at the planes ``plane_depth(steps_d11)`` (D, h, w)."""
        c = self.config
        n_planes = steps_d11.shape[0]
        score_dhw = torch.empty(n_planes, c.height, c.width, device=self.device)
        for start in range(0, n_planes, c.chunk_planes):
            stop = min(start + c.chunk_planes, n_planes)
            depth_dn = plane_depth(steps_d11[start:stop]).reshape(stop - start, -1)
            score_dhw[start:stop] = top_k_mean(self._zncc(pairs, depth_dn), min(c.top_k, n_src))
        return 1.0 - score_dhw

    @staticmethod
    def _parabola(cost_dhw: torch.Tensor, i_hw: torch.Tensor, plane_depth, n_planes: int):
        """Depth (h, w) of a parabola through the winner ``i_hw`` and its neighbours (the end
        planes use their inner neighbour's triple)."""
        ii = i_hw.clamp(1, n_planes - 2)
        cm, c0, cp = (cost_dhw.gather(0, (ii + j)[None])[0] for j in (-1, 0, 1))
        curv = cm - 2 * c0 + cp
        offset = torch.where(curv > 1e-9, 0.5 * (cm - cp) / curv.clamp(min=1e-9), torch.zeros_like(curv))
        return plane_depth((ii.float() + offset.clamp(-0.5, 0.5)) / (n_planes - 1))

    def _forward_backward(self, ref: _View, srcs: list[_View], sweep: _Sweep) -> torch.Tensor:
        """(h, w) bool: reference depths confirmed by a sweep from the best-agreeing source."""
        c = self.config
        h, w = c.height, c.width
        best = int(sweep.agree_shw.flatten(1).sum(1).argmax())
        other = [ref] + [s for j, s in enumerate(srcs) if j != best]
        lo = torch.full((h, w), float(self._coord(torch.tensor(c.min_depth))), device=self.device)
        hi = torch.full((h, w), float(self._coord(torch.tensor(c.max_depth))), device=self.device)
        src_depth_hw = self._sweep(srcs[best], other, lo, hi).depth_hw

        invK_44, K_44 = torch.eye(4, device=self.device), torch.eye(4, device=self.device)
        invK_44[:3, :3] = torch.linalg.inv(ref.K_33)
        K_44[:3, :3] = srcs[best].K_33
        src_T_ref = torch.tensor(invert_pose(srcs[best].world_T_cam) @ ref.world_T_cam, dtype=torch.float32,
                                 device=self.device)
        pts_4n = src_T_ref @ backproject_torch(sweep.depth_hw[None, None], invK_44[None])[0]
        uv_2n, z_1n = project_torch(pts_4n[None], K_44[None])
        u, v, z_n = uv_2n[0, 0].round().long(), uv_2n[0, 1].round().long(), z_1n[0, 0]
        inside = (z_n > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        seen = src_depth_hw[v.clamp(0, h - 1), u.clamp(0, w - 1)]
        ok = inside & (seen > 0) & ((seen - z_n).abs() <= c.fb_tolerance * z_n)
        return ok.reshape(h, w) & (sweep.depth_hw > 0)


SPEC = PluginSpec(
    name="planesweep",
    config=PlaneSweepConfig,
    description="Classical plane-sweep stereo (windowed ZNCC, best-k sources, WTA + parabola, "
                "peak-ratio and multi-view consistency filters); untrained baseline",
    target=PlaneSweep,
)
