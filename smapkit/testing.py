"""Shared test suites: every plugin of a stage must pass its interface's suite.

smapkit's own tests run each suite over every installed plugin of the group. A third-party
package can do the same for its plugin::

    from smapkit.testing import MVSNetSuite

    class TestMyNet(MVSNetSuite):
        plugin = "mynet"

A suite builds the plugin from its default config, so the defaults must work on CPU.
Scenes come from :func:`small_sequence`, a short rendered synthetic sequence (real images
and depth from real geometry), cached per test session.

Besides the shapes and types of the interface, the suites check behaviour a stub cannot
fake: a tracker's poses must lie near the ground truth after alignment (at most
``TrackerSuite.max_ate_m``; Sim3 alignment when the tracker sets
``scale_observable = False`` or ``trajectory_align = "sim3"``, as an up-to-scale tracker does), a completer must beat an all-zero prior against the
ground-truth depth, an MVS network must match it roughly, a fuser must reproduce it.
A plugin that does not claim this declares it with a class attribute, and the suite then
checks what it declares instead: ``claims_accuracy = False`` on a tracker (poses are not
scored), ``gives_prior = False`` on a completer (the prior must then be all zeros, i.e.
"no prior", as ``completer=none`` returns).
"""
from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np
import pytest

from smapkit.errors import SmapkitError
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

    max_ate_m = 0.05  # on the 3 s, easy-motion small sequence (the tracked part must move > 0.1 m)

    def test_poses_lie_near_the_ground_truth(self, instance: Tracker):
        from smapkit.evaluation.trajectory import ate

        if not getattr(instance, "claims_accuracy", True):
            pytest.skip(f"tracker={self.plugin} declares claims_accuracy = False")
        frames, ds = small_sequence()
        kmap = KeyframeMap()
        instance.start(ds.rig, kmap)
        results = [instance.track(f) for f in frames]
        instance.finish()
        ok = [r for r in results if r.ok]
        assert len(ok) >= 10, f"only {len(ok)} of {len(results)} frames tracked (ok=True)"
        ts = np.array([r.timestamp_ns for r in ok], np.int64)
        est = np.stack([r.world_T_cam for r in ok])
        by_ts = {f.timestamp_ns: f.gt_world_T_cam for f in frames}
        gt_ts = np.array(sorted(by_ts), np.int64)
        gt = np.stack([by_ts[t] for t in gt_ts])
        seen = np.stack([by_ts[t] for t in ts])
        travel = np.linalg.norm(np.diff(seen[:, :3, 3], axis=0), axis=1).sum()
        assert travel > 2 * self.max_ate_m  # the check can tell a moving camera from a still one
        up_to_scale = getattr(instance, "trajectory_align", "se3") == "sim3" or \
            not getattr(instance, "scale_observable", True)
        align = "sim3" if up_to_scale else "se3"
        try:
            err = ate(ts, est, gt_ts, gt, align=align)["ate_rmse_m"]
        except SmapkitError as exc:  # e.g. every pose the same: nothing to align
            raise AssertionError(f"ATE cannot be computed after {align} alignment: {exc}") from None
        assert err < self.max_ate_m, f"ATE {err:.3f} m after {align} alignment (camera moved {travel:.2f} m)"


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

    def test_prior_beats_zero_depth(self, instance: DepthCompleter):
        """Mean absolute error against the ground truth below half of a zero prior's (which
        is the mean true depth); a completer declaring ``gives_prior = False`` must return
        zeros instead."""
        from smapkit.geometry import sparse_depth_map

        ref = window_with_sources().reference
        sparse = sparse_depth_map(ref.observations, ref.camera)
        assert (sparse > 0).sum() >= 10  # there are points to complete
        prior = instance.complete(ref.image, sparse, ref.camera)
        if not getattr(instance, "gives_prior", True):
            assert not prior.depth.any(), f"completer={self.plugin} declares gives_prior = False"
            return
        valid = ref.gt_depth > 0
        err = np.abs(prior.depth[valid] - ref.gt_depth[valid]).mean()
        zero_err = ref.gt_depth[valid].mean()
        assert err < 0.5 * zero_err, f"mean error {err:.3f} m, a zero prior's {zero_err:.3f} m"


class MVSNetSuite(_Suite):
    group = "mvs"
    max_median_rel_error = 0.25

    def test_depth_matches_ground_truth_roughly(self, instance: MVSNet):
        from smapkit.geometry import sparse_depth_map

        window = window_with_sources()
        ref = window.reference
        completer = getattr(instance, "requires_completer", None) or "interp"  # e.g. mvs=spa: completer=spa
        prior = build("completer", completer).complete(ref.image, sparse_depth_map(ref.observations, ref.camera),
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
