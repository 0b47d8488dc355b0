"""Training tuples (a reference keyframe + its sources) from any dataset the loaders read.

Tuples are chosen exactly as at run time: the spec's tracker (``data.tracker``, default
``groundtruth``) makes the keyframes (and their landmarks, hence covisibility) and its keyframe
selector (``data.keyframes``, default ``penalty``: the paper's rule) picks the sources of each
keyframe; both are built through the registry. The index of a scene is computed once and
cached (``~/.cache/smapkit/tuples/<hash>.json``, or ``$SMAPKIT_CACHE``).

Each sample then reloads its views through the loader (random access over the loader's
records), resizes them to the working size, draws the reference's sparse points afresh with
:func:`smapkit.training.simulation.simulate_sparse_depth`, and applies the photometric augmentation of
:mod:`smapkit.training.augment`. Draws come from a generator seeded by the sample's key, so a batch is
the same whatever the worker or a resumed run.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import perturb_pose, resize_sparse_depth
from smapkit.core.types import PinholeCamera
from smapkit.io.atomic import atomic_write_text
from smapkit.training.simulation import SparseNoise, simulate_sparse_depth

log = logging.getLogger(__name__)

INDEX_VERSION = 1


@dataclass(frozen=True)
class TupleSpec:
    """How tuples are chosen from a scene (part of the index cache key): the ``tracker``'s
    keyframes every ``keyframe_distance``, each with the ``num_sources`` sources the
    ``keyframes`` selector picks (plugins built from their default configs with these settings)."""

    num_sources: int = 7
    keyframe_distance: float = 0.1
    tracker: str = "groundtruth"
    keyframes: str = "penalty"

    def cache_fields(self) -> dict:
        """The spec in the cache key; the plugins only where they are not the defaults, so
        the indexes made before they were settings stay valid."""
        default = TupleSpec()
        return {k: v for k, v in asdict(self).items()
                if k not in ("tracker", "keyframes") or v != getattr(default, k)}


@dataclass(frozen=True)
class SceneTuples:
    """``tuples``: (reference, source, ...) record indices into the scene's loader."""

    path: str
    tuples: tuple
    loader: tuple = ()
    """Extra settings of the scene's loader as sorted (key, value) pairs (e.g. a time split)."""


def cache_dir() -> Path:
    return Path(os.environ.get("SMAPKIT_CACHE", Path.home() / ".cache" / "smapkit")).expanduser() / "tuples"


def scene_folders(root: str | Path) -> list[Path]:
    """The scene folders under ``root`` (its sub-folders that are scenes), or ``root`` itself."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise SmapkitError(f"training data folder {root} not found")
    subs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    scenes = [p for p in subs if any(p.iterdir())]
    looks_like_scene = any((root / d).is_dir() for d in ("color", "images", "mav0", "rgb"))
    return [root] if looks_like_scene or not scenes else scenes


def build_plugin(group: str, name: str, who: str, **settings):
    """Plugin ``name`` of ``group``, built through the registry from its config with
    ``settings``; a setting its config lacks is one SmapkitError line starting with ``who``."""
    from smapkit.core.registry import default_registry

    registry = default_registry()
    try:
        config = registry.get(group, name).config(**settings)
    except TypeError as exc:
        raise SmapkitError(f"{who}: {exc}") from None
    return registry.build(group, name, config)


def build_loader(dataset: str, path: Path, options: tuple = ()):
    """A loader of ``dataset`` type for ``path`` that supports random access (records);
    ``options`` are more (key, value) settings of its config (``start``, ``max_frames``, ...)."""
    loader = build_plugin("dataset", dataset, f"dataset={dataset} loader settings {dict(options)}",
                          path=str(path), **dict(options))
    if not hasattr(loader, "records") or not hasattr(loader, "load_record"):
        raise SmapkitError(f"dataset={dataset} cannot be used for training: its loader has no random "
                           "access (records / load_record)")
    return loader


def index_scene(dataset: str, path: Path, spec: TupleSpec, options: tuple = ()) -> SceneTuples:
    """Tuples of one scene, from the cache or computed with the run-time keyframe rules;
    ``options``: extra loader settings, as in :func:`build_loader`."""
    ident = [INDEX_VERSION, dataset, str(path.resolve()), spec.cache_fields()] + ([list(options)] if options else [])
    key = hashlib.sha1(json.dumps(ident).encode()).hexdigest()[:16]
    cached = cache_dir() / f"{key}.json"
    if cached.is_file():
        data = json.loads(cached.read_text())
        return SceneTuples(str(path), tuple(tuple(t) for t in data["tuples"]), options)
    from smapkit.core.interfaces import keyframe_windows

    loader = build_loader(dataset, path, options)
    selector = build_plugin("keyframes", spec.keyframes, f"data.keyframes={spec.keyframes}",
                            num_sources=spec.num_sources)
    tracker = build_plugin("tracker", spec.tracker, f"data.tracker={spec.tracker}",
                           keyframe_distance=spec.keyframe_distance)
    by_ts = {int(r.timestamp_ns): i for i, r in enumerate(loader.records)}
    tuples = [tuple(by_ts[int(kf.timestamp_ns)] for kf in (window.reference,) + tuple(window.sources))
              for window in keyframe_windows(loader, tracker, selector) if len(window.sources) >= spec.num_sources]
    atomic_write_text(cached, json.dumps({"path": str(path), "dataset": dataset, "spec": asdict(spec),
                                          "tuples": tuples}))
    return SceneTuples(str(path), tuple(tuples), options)


@dataclass
class SampleOptions:
    """How one training sample is made."""

    height: int = 192
    width: int = 256
    noise: SparseNoise = field(default_factory=SparseNoise)
    augment: bool = True
    sparse_max_depth: float = 5.0
    sparse_max_residual: float = 2.0
    max_sources: int = 0
    """Use only the first (lowest-penalty) N sources of each tuple (0: all)."""
    pose_sigma_t: float = 0.0
    """Error of each source pose the network sees, metres per axis (relative to the reference)."""
    pose_sigma_deg: float = 0.0
    """The same in orientation, degrees per axis."""


class TupleDataset(torch.utils.data.Dataset):
    """Map-style dataset over ``(tuple index, sample seed)`` keys.

    An item is a dict of tensors: ``images`` (V, 3, H, W) RGB in [0, 1] (view 0 = reference),
    ``depth`` (V, 1, H, W) metres (0 = invalid), ``K`` (4, 4) at (H, W), ``world_T_cam``
    (V, 4, 4) relative to the reference as the network sees it (each source ``@ [Exp(r) | dt]``
    with the options' pose error, a tracker's), ``gt_world_T_cam`` (V, 4, 4) the exact one (for
    losses), ``sparse`` (1, H, W) metres.
    """

    def __init__(self, dataset: str, scenes: list[SceneTuples], options: SampleOptions,
                 single_view: bool = False) -> None:
        self.dataset, self.options, self.single_view = dataset, options, single_view
        self.scenes = [s for s in scenes if s.tuples]
        self.items = [(si, ti) for si, s in enumerate(self.scenes) for ti in range(len(s.tuples))]
        self._loaders: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self.items)

    def _loader(self, si: int):
        if si not in self._loaders:
            self._loaders[si] = build_loader(self.dataset, Path(self.scenes[si].path), self.scenes[si].loader)
        return self._loaders[si]

    def __getitem__(self, key) -> dict[str, torch.Tensor]:
        index, seed = key if isinstance(key, tuple) else (key, key)
        from smapkit.training.augment import augment_views

        o = self.options
        si, ti = self.items[index]
        loader = self._loader(si)
        ids = self.scenes[si].tuples[ti]
        ids = ids[:1] if self.single_view else ids[:1 + o.max_sources] if o.max_sources > 0 else ids
        rng = np.random.default_rng([int(seed), int(index)])
        camera: PinholeCamera = loader.rig.camera
        cam_w = camera.scaled(o.width, o.height)
        images, depths, poses = [], [], []
        for j, rec_id in enumerate(ids):
            record = loader.records[rec_id]
            image, depth = loader.load_record(record)
            if image is None or depth is None or record.gt_world_T_cam is None:
                raise SmapkitError(f"training tuple view {record.image_path} lacks an image, depth or pose")
            if image.ndim == 2:
                image = np.repeat(image[..., None], 3, axis=2)
            if j == 0:
                sparse = simulate_sparse_depth(image, depth, camera, o.noise, rng, o.sparse_max_depth,
                                               o.sparse_max_residual)
            images.append(cv2.resize(image, (o.width, o.height), interpolation=cv2.INTER_AREA)
                          if image.shape[:2] != (o.height, o.width) else image)
            depths.append(cv2.resize(depth, (o.width, o.height), interpolation=cv2.INTER_NEAREST)
                          if depth.shape != (o.height, o.width) else depth)
            poses.append(np.asarray(record.gt_world_T_cam, np.float64))
        sparse = resize_sparse_depth(sparse, o.height, o.width)
        images = np.stack(images)
        if o.augment:
            images = augment_views(images, rng)
        rel = np.linalg.inv(poses[0]) @ np.stack(poses)
        seen = rel.copy()
        if o.pose_sigma_t > 0 or o.pose_sigma_deg > 0:
            for j in range(1, len(seen)):
                seen[j] = perturb_pose(rel[j], rng, o.pose_sigma_t, o.pose_sigma_deg)
        K = np.eye(4, dtype=np.float32)
        K[:3, :3] = cam_w.K
        return {"images": torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0,
                "depth": torch.from_numpy(np.stack(depths).astype(np.float32))[:, None],
                "K": torch.from_numpy(K), "world_T_cam": torch.from_numpy(seen.astype(np.float32)),
                "gt_world_T_cam": torch.from_numpy(rel.astype(np.float32)),
                "sparse": torch.from_numpy(sparse)[None]}


def load_tuples(dataset: str, root: str, spec: TupleSpec, max_scenes: int | None = None,
                loader: dict | None = None) -> list[SceneTuples]:
    """Index every scene under ``root`` (cached); ``loader``: extra settings of every scene's
    loader (e.g. ``{"max_frames": 90}``: only the first 90 frames of each recording)."""
    scenes = scene_folders(root)[:max_scenes] if max_scenes else scene_folders(root)
    options = tuple(sorted((loader or {}).items()))
    out = []
    for i, path in enumerate(scenes):
        out.append(index_scene(dataset, path, spec, options))
        if (i + 1) % 25 == 0:
            log.info("indexed %d / %d scenes under %s", i + 1, len(scenes), root)
    n = sum(len(s.tuples) for s in out)
    if n == 0:
        raise SmapkitError(f"no training tuples under {root}: the scenes have no keyframe with "
                           f"{spec.num_sources} sources (too short, or without depth and poses?)")
    log.info("%s: %d scenes, %d tuples", root, len(out), n)
    return out
