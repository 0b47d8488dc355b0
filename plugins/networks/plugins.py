"""The network plugins: ``completer=spa``, ``mvs=simplerecon`` and ``mvs=spa``.

Each loads its network from a weights file (:mod:`.checkpoint`; ``weights=shipped`` is the
file under ``weights/``), runs it at a working resolution (``height`` rows, width from the
camera's aspect ratio unless given, multiples of 32) and returns depth at the camera's size.
``mvs=spa`` needs the prior of ``completer=spa``: its depth centres the cost volume and its
decoder features (``DepthPrior.decoder_features``) enter the MVS decoder; the two declare it
(``requires_decoder_features``, ``provides_decoder_features``), so a run refuses another
completer. ``refine=sweep`` (the
``mvs=spa_checked`` preset, the default run's MVS) checks a network's depth with a narrow
plane sweep around it and keeps the pixels the sweep confirms.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from smapkit.core.devices import resolve_device
from smapkit.core.geometry import sparse_depth_map
from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import DepthCompleter, MVSNet, PluginSpec
from smapkit.core.types import DepthPrediction, DepthPrior, KeyframeWindow, PinholeCamera
from smapkit_plugins.networks.blocks import folded_for_inference
from smapkit_plugins.networks.checkpoint import build_module, resolve_weights, save_weights
from smapkit_plugins.networks.completion import CompletionNet, CompletionNetConfig
from smapkit_plugins.networks.inputs import K_tensor, image_tensor, resize_sparse_depth, upsample_depth, working_size
from smapkit_plugins.networks.mvs import MVSNet as MVSNetwork
from smapkit_plugins.networks.mvs import MVSNetConfig
from smapkit_plugins.networks.traced import TracedForInference
from smapkit_plugins.mvs.planesweep import PlaneSweep, PlaneSweepConfig

log = logging.getLogger(__name__)

_REFINE = ("none", "sweep")


def inference_copy(net: torch.nn.Module, jit: bool):
    """What a plugin runs: ``net`` with its BatchNorms folded, traced when ``jit``."""
    fast = folded_for_inference(net)
    return TracedForInference(fast) if jit else fast


def refining_sweep(sweep: PlaneSweepConfig, width: int, height: int, max_sources: int, device: str) -> PlaneSweep:
    """The plane sweep of ``refine=sweep``: ``sweep`` at the network's working size, on at most
    the network's sources (fewer with a smaller ``sweep.max_sources``), searching the band
    around the depth it is handed as a prior. ValueError on bad settings."""
    return PlaneSweep(dataclasses.replace(sweep, width=width, height=height, use_prior=True,
                                          max_sources=min(sweep.max_sources, max_sources), device=device))


@dataclass
class SpaCompleterConfig:
    """SPA-MVSNet's single-view depth-completion network."""

    weights: str = "shipped"
    """Weights file, or "shipped" (weights/spa.pt, the jointly fine-tuned completion module)."""
    height: int = 192
    """Working rows (multiple of 32)."""
    width: int = 0
    """Working columns; 0 keeps the camera's aspect ratio."""
    device: str = "auto"
    """auto (CUDA when available), cpu or cuda."""
    jit: bool = True
    """Run the network through frozen TorchScript traces (:mod:`.traced`): one for the camera
    traced before the first frame (``prepare``), others for input shapes met twice; false runs
    it eagerly (same depth)."""


class SpaCompleter(DepthCompleter):
    """Dense depth prior + decoder features from an image and its sparse depth."""
    concurrent = True   # no state changes per call (pipeline.depth_workers)

    #: its priors carry the decoder's five feature maps, which mvs=spa fuses
    provides_decoder_features = True

    def __init__(self, config: SpaCompleterConfig | None = None) -> None:
        self.config = c = config or SpaCompleterConfig()
        self.device = resolve_device(c.device)
        path = resolve_weights(c.weights, "spa.pt", "completer=spa")
        self.net = build_module(path, "completion", CompletionNet, CompletionNetConfig, "completer=spa").to(self.device)
        self.fast = inference_copy(self.net, c.jit)     # what runs; self.net is what adapts and saves

    def prepare(self, camera: PinholeCamera) -> None:
        """With ``jit``: trace the network at the camera's working size before the run."""
        if isinstance(self.fast, TracedForInference):
            h, w = working_size(camera, self.config.height, self.config.width)
            example = torch.zeros(1, 1, h, w, device=self.device)
            example[..., h // 2, w // 2] = 2.0
            with torch.no_grad():
                self.fast.prepare(torch.rand(1, 3, h, w, device=self.device), example)

    def complete(self, image: np.ndarray, sparse_depth: np.ndarray, camera: PinholeCamera) -> DepthPrior:
        h, w = working_size(camera, self.config.height, self.config.width)
        img = image_tensor(image, h, w)[None].to(self.device)
        sparse = torch.from_numpy(resize_sparse_depth(sparse_depth, h, w))[None, None].to(self.device)
        with torch.no_grad():
            out = self.fast(img, sparse)
        depth = upsample_depth(out.depth_b1hw, camera.height, camera.width)
        if not (sparse > 0).any():
            log.warning("completer=spa: no sparse points; the prior is the network's single-view guess")
        return DepthPrior(depth=depth, decoder_features=tuple(out.features))


@dataclass
class SimpleReconConfig:
    """SimpleRecon-style MVS network (fronto-parallel cost volume with metadata)."""

    weights: str = "shipped"
    """Weights file, or "shipped" (weights/simplerecon.pt)."""
    height: int = 192
    width: int = 0
    max_sources: int = 7
    """Use at most this many source keyframes of the window."""
    device: str = "auto"
    jit: bool = True
    """Run the network through frozen TorchScript traces (:mod:`.traced`): one for the camera
    traced before the first frame (``prepare``), others for input shapes met twice; false runs
    it eagerly (same depth)."""
    refine: str = "none"
    """"none": the network's dense depth as it is. "sweep": a photometric check of it (beyond
    the paper): a plane sweep in a narrow band around the network's depth (``sweep``, windowed
    ZNCC over the sources, :mod:`smapkit_plugins.mvs.planesweep`) refines each pixel and keeps
    only those its filters confirm; the rest get depth 0, or with ``refine_keep`` keep the
    network's depth at confidence 0 (for a fuser's ``min_confidence``)."""
    sweep: PlaneSweepConfig = field(default_factory=lambda: PlaneSweepConfig(
        num_planes=24, use_prior=True, prior_band=0.2))
    """The refining sweep (its working size follows the network's; its sources are the
    network's, at most ``sweep.max_sources``)."""
    refine_keep: bool = False
    """Keep unconfirmed pixels' network depth (at ``unconfirmed_confidence``) instead of
    dropping them."""
    unconfirmed_confidence: float = 0.0
    """With ``refine_keep``: the confidence of the network's depth where the check did not
    confirm it (confirmed pixels carry the sweep's, at least ``sweep.min_confidence``). A fuser
    that weights by confidence (``fuser=torch_tsdf fuser.confidence_weight=true``) then lets
    confirmed depth dominate and the network fill the holes."""
    refine_fill_px: int = 0
    """Fill the unconfirmed pixels within this many working-size pixels of a confirmed one (at
    ``unconfirmed_confidence``): the check's small holes in textureless walls and floors, its
    large unconfirmed regions still dropped (0 = off; ``refine_keep`` keeps them all)."""
    refine_fill_from: str = "network"
    """What fills them: "network" (its depth) or "confirmed" (a Gaussian-weighted mean of the
    confirmed depth around the pixel, sigma half the radius, where it agrees with the network's
    depth within ``refine_fill_agree``)."""
    refine_fill_agree: float = 0.05
    """With ``refine_fill_from="confirmed"``: the largest relative difference from the network's
    depth that a fill may have (it guards against a mean taken across a depth edge)."""
    refine_fill_min_share: float = 0.0
    """With ``refine_fill_from="confirmed"``: the least Gaussian-weighted share of confirmed
    pixels around a filled one (0 = any): where the check confirms only scattered pixels (real
    frames), their mean is not taken as a surface."""
    refine_fill_max_spread: float = 0.0
    """With ``refine_fill_from="confirmed"``: the largest relative Gaussian-weighted standard
    deviation of the confirmed depth around a filled pixel (0 = any): no mean across a depth edge."""


@dataclass
class SpaMVSConfig(SimpleReconConfig):
    """SPA-MVSNet: the cost volume centred on the completion prior, completion features fused."""

    weights: str = "shipped"
    """Weights file, or "shipped" (weights/spa.pt)."""
    interval: float = 0.0
    """Override the prior-guided surface spacing (m); 0 keeps the trained value (0.04)."""


def unconfirmed_fill(network_hw: np.ndarray, checked_hw: np.ndarray, radius_px: int, source: str,
                     agree: float, everywhere: bool = False, min_share: float = 0.0,
                     max_spread: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(HxW bool, HxW float32): which pixels the check left unconfirmed (``checked_hw`` 0) get a
    depth, and that depth. Those within ``radius_px`` pixels of a confirmed one, or with
    ``everywhere`` all of them. ``source`` "network": the network's depth ``network_hw``;
    "confirmed": the Gaussian-weighted mean of the confirmed depth around the pixel (sigma half
    the radius), kept where it lies within ``agree`` (relative) of the network's depth, where
    the weighted share of confirmed pixels is at least ``min_share`` and, with ``max_spread``
    > 0, their weighted relative standard deviation at most ``max_spread``."""
    confirmed = checked_hw > 0
    filled = ~confirmed
    if not everywhere:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
        filled &= cv2.dilate(confirmed.astype(np.uint8), kernel) > 0
    if source == "network":
        return filled, network_hw
    sigma = max(1.0, radius_px / 2.0)
    depth = np.where(confirmed, checked_hw, 0).astype(np.float32)
    weight = np.maximum(cv2.GaussianBlur(confirmed.astype(np.float32), (0, 0), sigma), 1e-6)
    mean = cv2.GaussianBlur(depth, (0, 0), sigma) / weight
    filled &= (weight > max(1e-3, min_share)) & (np.abs(mean - network_hw) <= agree * network_hw)
    if max_spread > 0:
        spread = np.sqrt(np.maximum(cv2.GaussianBlur(depth ** 2, (0, 0), sigma) / weight - mean ** 2, 0.0))
        filled &= spread <= max_spread * mean
    return filled, mean


class _NetworkMVS(MVSNet):
    concurrent = True   # no state changes per call (pipeline.depth_workers)
    shipped = ""
    name = ""

    def __init__(self, config) -> None:
        self.config = c = config
        if c.max_sources < 1:
            raise SmapkitError(f"mvs={self.name}: max_sources must be >= 1")
        self.device = resolve_device(c.device)
        path = resolve_weights(c.weights, self.shipped, f"mvs={self.name}")
        self.net = build_module(path, "mvs", MVSNetwork, MVSNetConfig, f"mvs={self.name}").to(self.device)
        if getattr(c, "interval", 0.0) > 0:
            self.net.cfg.interval = float(c.interval)
        self.fast = inference_copy(self.net, c.jit)     # what runs; self.net is what adapts and saves
        if c.refine_fill_from not in ("network", "confirmed"):
            raise SmapkitError(f"mvs={self.name}: refine_fill_from={c.refine_fill_from!r}; choose network or confirmed")
        if c.refine_fill_agree <= 0:
            raise SmapkitError(f"mvs={self.name}: refine_fill_agree={c.refine_fill_agree} must be > 0")
        if not 0.0 <= c.refine_fill_min_share < 1.0 or c.refine_fill_max_spread < 0:
            raise SmapkitError(f"mvs={self.name}: refine_fill_min_share={c.refine_fill_min_share} must be in [0, 1) "
                               f"and refine_fill_max_spread={c.refine_fill_max_spread} >= 0")
        if c.refine_fill_px < 0:
            raise SmapkitError(f"mvs={self.name}: refine_fill_px={c.refine_fill_px} must be >= 0")
        if not 0.0 <= c.unconfirmed_confidence <= 1.0:
            raise SmapkitError(f"mvs={self.name}: unconfirmed_confidence={c.unconfirmed_confidence} must be in [0, 1]")
        if c.refine not in _REFINE:
            raise SmapkitError(f"mvs={self.name}: refine={c.refine!r}; choose one of {', '.join(_REFINE)}")
        if c.refine == "sweep":
            self._check(c.sweep.width, c.sweep.height)     # a bad sweep setting fails here, not mid-run

    def _check(self, w: int, h: int) -> PlaneSweep:
        c = self.config
        try:
            return refining_sweep(c.sweep, w, h, c.max_sources, str(self.device))
        except ValueError as exc:
            raise SmapkitError(f"mvs={self.name}: {exc}") from None

    def prepare(self, camera: PinholeCamera) -> None:
        """With ``jit``: trace the network for windows of ``max_sources`` sources at the
        camera's working size before the run (windows with fewer are traced when met twice)."""
        if not isinstance(self.fast, TracedForInference):
            return
        h, w = working_size(camera, self.config.height, self.config.width)
        v = 1 + self.config.max_sources
        poses = torch.eye(4).repeat(1, v, 1, 1)
        poses[0, :, 0, 3] = torch.linspace(0.0, 0.1 * (v - 1), v)
        prior, features = self._example_prior(h, w)
        with torch.no_grad():
            self.fast.prepare(torch.rand(1, v, 3, h, w, device=self.device), K_tensor(camera, h, w)[None].to(self.device),
                              poses.to(self.device), prior, features)

    def _example_prior(self, h: int, w: int):
        """What :meth:`_prior` hands the network, with these shapes (values do not matter)."""
        return None, None

    def predict(self, window: KeyframeWindow, prior: DepthPrior | None = None) -> DepthPrediction:
        depth = self.network_depth(window, prior)
        if self.config.refine == "none":
            return DepthPrediction(depth=depth)
        checked = self.checked(window, depth)
        c = self.config
        if not (c.refine_keep or c.refine_fill_px > 0):
            return checked
        filled, fill = unconfirmed_fill(depth, checked.depth, c.refine_fill_px, c.refine_fill_from,
                                        c.refine_fill_agree, everywhere=c.refine_keep,
                                        min_share=c.refine_fill_min_share, max_spread=c.refine_fill_max_spread)
        return DepthPrediction(depth=np.where(filled, fill, checked.depth).astype(np.float32),
                               confidence=np.where(filled, np.float32(c.unconfirmed_confidence),
                                                   checked.confidence).astype(np.float32))

    def checked(self, window: KeyframeWindow, depth: np.ndarray) -> DepthPrediction:
        """The photometric check (``sweep``) of ``depth`` (HxW metres of the reference): depth 0
        where it does not confirm it."""
        ref = window.reference
        h, w = working_size(ref.camera, self.config.height, self.config.width)
        return self._check(w, h).predict(window, DepthPrior(depth=depth))

    def network_depth(self, window: KeyframeWindow, prior: DepthPrior | None = None) -> np.ndarray:
        """The network's dense depth of the window's reference, HxW float32 metres."""
        ref = window.reference
        sources = tuple(window.sources)[: self.config.max_sources]
        if not sources:
            raise SmapkitError(f"mvs={self.name}: the window of keyframe {ref.keyframe_id} has no sources")
        h, w = working_size(ref.camera, self.config.height, self.config.width)
        views = (ref,) + sources
        for kf in views:
            if kf.image.shape[:2] != (kf.camera.height, kf.camera.width):
                raise SmapkitError(f"mvs={self.name}: keyframe {kf.keyframe_id} image is "
                                   f"{kf.image.shape[1]}x{kf.image.shape[0]} but its camera says "
                                   f"{kf.camera.width}x{kf.camera.height}")
        images = torch.stack([image_tensor(kf.image, h, w) for kf in views])[None].to(self.device)
        K = K_tensor(ref.camera, h, w)[None].to(self.device)
        poses = torch.from_numpy(np.stack([np.asarray(kf.world_T_cam, np.float64) for kf in views]))
        # poses relative to the reference in float64 first, so large world coordinates keep precision
        rel = torch.linalg.inv(poses[:1]) @ poses
        prior_t, feats = self._prior(prior, ref, h, w)
        with torch.no_grad():
            out = self.fast(images, K, rel.float()[None].to(self.device), prior_t, feats)
        return upsample_depth(out.depth_b1hw, ref.camera.height, ref.camera.width)

    def _prior(self, prior, ref, h, w):
        return None, None


class SimpleReconMVS(_NetworkMVS):
    """The paper's baseline MVS network (no prior)."""

    shipped = "simplerecon.pt"
    name = "simplerecon"

    def __init__(self, config: SimpleReconConfig | None = None) -> None:
        super().__init__(config or SimpleReconConfig())


class SpaMVS(_NetworkMVS):
    """SPA-MVSNet; see the module docstring."""

    shipped = "spa.pt"
    name = "spa"
    #: it needs the prior's depth and decoder features: a completer with provides_decoder_features
    requires_decoder_features = True

    def __init__(self, config: SpaMVSConfig | None = None) -> None:
        super().__init__(config or SpaMVSConfig())

    def pseudo_label(self, window: KeyframeWindow, completer: DepthCompleter) -> np.ndarray:
        """Adaptation's pseudo-label of a window (``adapt.w_pseudo``): the network's depth where
        the photometric check confirms it (HxW metres, 0 elsewhere), from the weights as they
        are before adapting."""
        ref = window.reference
        prior = completer.complete(ref.image, sparse_depth_map(ref.observations, ref.camera), ref.camera)
        return self.checked(window, self.network_depth(window, prior)).depth

    def adapt(self, windows: list[KeyframeWindow], completer: DepthCompleter, options: dict[str, str],
              out_path: Path) -> dict:
        """Self-supervised fine-tuning on a recording's windows (``python -m smapkit.adapt``);
        writes this network and the completer's to ``out_path``; returns the loss over all
        windows before and after, and the step history."""
        from smapkit_plugins.networks.adaptation import AdaptOptions, adapt_networks

        if not isinstance(completer, SpaCompleter):
            raise SmapkitError("mvs=spa adapts together with completer=spa; add completer=spa")
        known = [f.name for f in dataclasses.fields(AdaptOptions)]
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise SmapkitError(f"unknown adaptation option adapt.{unknown[0]} (known: {', '.join(known)})")
        try:  # OmegaConf checks and converts the values against the dataclass's types
            opts = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(AdaptOptions),
                                                       OmegaConf.from_dotlist([f"{k}={v}" for k, v in options.items()])))
        except OmegaConfBaseException as exc:
            raise SmapkitError(f"adaptation options: {str(exc).splitlines()[0]}") from None
        pseudo = [self.pseudo_label(w, completer) for w in windows] if opts.w_pseudo > 0 else None
        result = adapt_networks(completer.net, self.net, windows, self.config.height, self.config.width,
                                opts, self.device, pseudo)
        completer.fast = inference_copy(completer.net, completer.config.jit)
        self.fast = inference_copy(self.net, self.config.jit)
        save_weights(out_path, {"completion": completer.net, "mvs": self.net},
                     {"adapted": {"options": dataclasses.asdict(opts), "windows": len(windows),
                                  "before": result["before"], "after": result["after"]}})
        return result

    def _example_prior(self, h: int, w: int):
        cfg = self.net.cfg
        depth = torch.full((1, 1, h, w), 2.0, device=self.device)
        if cfg.fuse == "none":
            return depth, None
        return depth, [torch.rand(1, c, h // 2 ** i, w // 2 ** i, device=self.device)
                       for i, c in enumerate(cfg.prior_feature_channels)]

    def _prior(self, prior, ref, h, w):
        cfg = self.net.cfg
        if prior is None or not np.any(prior.depth > 0):
            if cfg.fuse != "none":
                raise SmapkitError(f"mvs=spa: keyframe {ref.keyframe_id} came without a depth prior; "
                                   "mvs=spa needs completer=spa")
            log.warning("mvs=spa: keyframe %d has no prior depth; using the plain volume", ref.keyframe_id)
            return None, None
        depth = torch.from_numpy(np.ascontiguousarray(prior.depth, np.float32))[None, None]
        depth = F.interpolate(depth, size=(h, w), mode="nearest").to(self.device)
        feats = None
        if cfg.fuse != "none":
            given = prior.decoder_features or ()
            if len(given) != 5:
                raise SmapkitError(f"mvs=spa: the prior of keyframe {ref.keyframe_id} has "
                                   f"{len(given)} decoder feature maps; mvs=spa fuses the 5 decoder maps "
                                   "of completer=spa (choose completer=spa)")
            feats = [f.to(self.device) if f.shape[-2:] == (h // 2 ** i, w // 2 ** i)
                     else F.interpolate(f.to(self.device), size=(h // 2 ** i, w // 2 ** i), mode="bilinear",
                                        align_corners=False)
                     for i, f in enumerate(given)]
        return depth, feats


SPEC_COMPLETER = PluginSpec(name="spa", config=SpaCompleterConfig, target=SpaCompleter,
                            description="SPA-MVSNet's depth-completion network (sparse points + image -> dense prior)")
SPEC_SIMPLERECON = PluginSpec(name="simplerecon", config=SimpleReconConfig, target=SimpleReconMVS,
                              description="SimpleRecon-style MVS network with a fronto-parallel metadata cost volume")
SPEC_SPA = PluginSpec(name="spa", config=SpaMVSConfig, target=SpaMVS,
                      description="SPA-MVSNet: cost volume around the completion prior, its features fused")
