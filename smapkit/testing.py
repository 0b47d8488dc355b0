"""Shared test suites: every plugin of a stage must pass its interface's suite.

smapkit's own tests run each suite over every installed plugin of the group. A third-party
package can do the same for its plugin::

    from smapkit.testing import MVSNetSuite

    class TestMyNet(MVSNetSuite):
        plugin = "mynet"

A suite builds the plugin from its default config, so the defaults must work on CPU.
Scenes come from :func:`small_sequence`, a short rendered synthetic sequence (real images
and depth from real geometry), cached per test session.
"""
from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np
import pytest

from smapkit.interfaces import Dataset, DepthCompleter, Fuser, KeyframeMap, KeyframeSelector, MVSNet, Tracker
from smapkit.registry import default_registry
from smapkit.types import Frame, KeyframeWindow


@functools.lru_cache(maxsize=None)
def small_sequence(width: int = 160, height: int = 120,
                   duration_s: float = 3.0) -> tuple[tuple[Frame, ...], Dataset]:
    """Frames of a short synthetic sequence (easy motion), with GT pose and depth."""
    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset

    cache = Path(tempfile.gettempdir()) / "smapkit-test-cache"
    ds = SyntheticDataset(SyntheticConfig(width=width, height=height, duration_s=duration_s,
                                          cache_dir=str(cache)))
    return tuple(ds), ds


def build(group: str, name: str):
    spec = default_registry().get(group, name)
    return default_registry().build(group, name, spec.config())


def tracked_map(num_frames: int = 60) -> tuple[KeyframeMap, list[int]]:
    """A keyframe map filled by the ground-truth tracker over the small sequence."""
    frames, ds = small_sequence()
    tracker = build("tracker", "groundtruth")
    kmap = KeyframeMap()
    tracker.start(ds.rig, kmap)
    ids = []
    for frame in frames[:num_frames]:
        res = tracker.track(frame)
        if res.keyframe is not None:
            ids.append(res.keyframe.keyframe_id)
    tracker.finish()
    return kmap, ids


def window_with_sources(num_sources: int = 4) -> KeyframeWindow:
    """A reference keyframe with its nearest earlier keyframes as sources."""
    kmap, ids = tracked_map()
    ref = kmap.get(ids[-1])
    return KeyframeWindow(ref, tuple(kmap.get(i) for i in ids[-1 - num_sources:-1]))


def _names(group: str) -> list[str]:
    return sorted(default_registry().specs(group))


class _Suite:
    group: str = ""
    plugin: str = ""

    @pytest.fixture
    def instance(self):
        return build(self.group, self.plugin)


class TrackerSuite(_Suite):
    group = "tracker"

    def test_one_pose_per_frame_and_keyframes_in_map(self, instance: Tracker):
        frames, ds = small_sequence()
        kmap = KeyframeMap()
        instance.start(ds.rig, kmap)
        results = [instance.track(f) for f in frames[:40]]
        instance.finish()
        assert [r.frame_index for r in results] == [f.index for f in frames[:40]]
        poses = np.stack([r.world_T_cam for r in results])
        assert poses.shape == (40, 4, 4) and np.isfinite(poses).all()
        assert np.allclose(poses[:, 3], [0, 0, 0, 1])
        kf_ids = [r.keyframe.keyframe_id for r in results if r.keyframe is not None]
        assert len(kf_ids) >= 2 and kmap.ids() == kf_ids


class KeyframeSelectorSuite(_Suite):
    group = "keyframes"

    def test_window_has_reference_and_distinct_sources(self, instance: KeyframeSelector):
        kmap, ids = tracked_map()
        window = instance.select(kmap, ids[-1])
        assert window is not None
        assert window.reference.keyframe_id == ids[-1]
        src = [s.keyframe_id for s in window.sources]
        assert 1 <= len(src) <= 7 and len(set(src)) == len(src)
        assert ids[-1] not in src and set(src) <= set(ids)


class DepthCompleterSuite(_Suite):
    group = "completer"

    def test_prior_is_dense_float_depth_of_the_image_size(self, instance: DepthCompleter):
        from smapkit.geometry import sparse_depth_map

        ref = window_with_sources().reference
        sparse = sparse_depth_map(ref.observations, ref.camera)
        prior = instance.complete(ref.image, sparse, ref.camera)
        assert prior.depth.shape == sparse.shape and prior.depth.dtype == np.float32
        assert np.isfinite(prior.depth).all() and (prior.depth >= 0).all()


class MVSNetSuite(_Suite):
    group = "mvs"
    max_median_rel_error = 0.25

    def test_depth_matches_ground_truth_roughly(self, instance: MVSNet):
        from smapkit.geometry import sparse_depth_map

        window = window_with_sources()
        ref = window.reference
        prior = build("completer", "interp").complete(ref.image, sparse_depth_map(ref.observations, ref.camera),
                                                      ref.camera)
        pred = instance.predict(window, prior)
        assert pred.depth.shape == (ref.camera.height, ref.camera.width) and pred.depth.dtype == np.float32
        assert np.isfinite(pred.depth).all() and (pred.depth >= 0).all()
        valid = (pred.depth > 0) & (ref.gt_depth > 0)
        assert valid.mean() > 0.2
        rel = np.abs(pred.depth[valid] - ref.gt_depth[valid]) / ref.gt_depth[valid]
        assert np.median(rel) < self.max_median_rel_error


class FuserSuite(_Suite):
    group = "fuser"

    def test_fused_ground_truth_depth_gives_a_coloured_surface(self, instance: Fuser):
        frames, _ = small_sequence()
        views = frames[::8][:5]
        for f in views:
            instance.integrate(f.gt_depth, f.image, f.camera, f.gt_world_T_cam)
        mesh = instance.extract_mesh()
        assert len(mesh.triangles) > 100
        assert mesh.vertex_colors is not None and mesh.vertex_colors.min() >= 0 and mesh.vertex_colors.max() <= 1
        f = views[len(views) // 2]
        rendered = instance.render_depth(f.camera, f.gt_world_T_cam)
        both = (rendered > 0) & (f.gt_depth > 0)
        assert both.mean() > 0.5
        assert np.median(np.abs(rendered[both] - f.gt_depth[both])) < 0.05


SUITES = {"tracker": TrackerSuite, "keyframes": KeyframeSelectorSuite, "completer": DepthCompleterSuite,
          "mvs": MVSNetSuite, "fuser": FuserSuite}
