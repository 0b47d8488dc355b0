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
``scale_observable = False`` or ``trajectory_align = "sim3"``, as an up-to-scale tracker does),
a completer must beat a constant prior (the median of the sparse points everywhere), an MVS
network must beat the prior it is given, a fuser's mesh of the ground-truth depth must lie on
the scene's surface and cover it. Each limit is a share of the baseline's error, written with
the margins measured on the real plugins beside it.

Plugins never see the ground truth: the suites hand them frames and keyframes whose
``gt_depth`` and ``gt_world_T_cam`` are None (:func:`~smapkit.core.types.without_ground_truth`,
the helper the pipeline and adaptation use too) and score them against their own copy, so a
plugin that reads those fields fails (it crashes, or falls back and is not accurate).

A plugin that does not claim this declares it with a class attribute (declared, with its
default, on the stage interface; :mod:`smapkit.core.capabilities`), and the suite then
checks what it declares instead: ``claims_accuracy = False`` on a tracker (poses are not
scored), ``gives_prior = False`` on a completer (the prior must then be all zeros, i.e.
"no prior", as ``completer=none`` returns), ``claims_accuracy = False`` on an MVS network
(a baseline made from its prior, as ``mvs=prior`` which returns the prior: its depth must
then be no less accurate than that prior, and need not be more). ``reads_ground_truth = True`` on a
tracker says it is an oracle that needs the ground truth (``tracker=groundtruth`` reports the
dataset's poses and simulates VIO points from the ground-truth depth): it alone gets the
frames with their ground truth, so passing its pose check shows that it hands the poses on,
not that it can track. An MVS declaring ``requires_decoder_features = True`` is given the
prior of an installed completer declaring ``provides_decoder_features`` (``completer=spa``).
"""
from __future__ import annotations

from dataclasses import replace

import functools
import tempfile
from pathlib import Path

import numpy as np
import pytest

from smapkit.core.capabilities import declared, handed_to
from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import Dataset, DepthCompleter, Fuser, KeyframeMap, KeyframeSelector, MVSNet, Tracker
from smapkit.core.registry import default_registry
from smapkit.core.types import (DepthPrediction, DepthPrior, Frame, Keyframe, KeyframeWindow,  # noqa: F401
                                per_frame, without_ground_truth)


@functools.lru_cache(maxsize=None)
def small_sequence(width: int = 160, height: int = 120,
                   duration_s: float = 3.0) -> tuple[tuple[Frame, ...], Dataset]:
    """Frames of a short synthetic sequence (easy motion), with GT pose and depth."""
    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset

    cache = Path(tempfile.gettempdir()) / "smapkit-test-cache"
    ds = SyntheticDataset(SyntheticConfig(width=width, height=height, duration_s=duration_s,
                                          cache_dir=str(cache)))
    return tuple(ds), ds


class SmallSequenceReplay:
    """The first ``limit`` frames of :func:`small_sequence` as a dataset (all when None), for
    pipeline tests that do not need a loader."""

    def __init__(self, limit: int | None = None) -> None:
        frames, self.ds = small_sequence()
        self.frames = frames[:limit]

    @property
    def rig(self):
        return self.ds.rig

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)


def check_depth_on_demand(dataset: Dataset) -> None:
    """AssertionError unless ``dataset.iter_frames(gt_depth=False)`` yields the frames of
    ``iter(dataset)`` without their depth maps and ``dataset.gt_depth_at`` gives each one's
    as the stream does (a loader's own resizing, undistortion and ``depth_max_m`` included);
    a loader test calls it on a dataset with depth."""
    eager = list(dataset)
    lazy = list(dataset.iter_frames(gt_depth=False))
    assert [f.timestamp_ns for f in lazy] == [f.timestamp_ns for f in eager]
    assert all(f.gt_depth is None for f in lazy), "iter_frames(gt_depth=False) read depth maps"
    assert all(f.gt_depth is not None for f in eager), "the dataset has no depth to check"
    for a, b in zip(eager, lazy):
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(dataset.gt_depth_at(b.timestamp_ns), a.gt_depth)
    assert dataset.gt_depth_at(eager[-1].timestamp_ns + 1) is None, "a depth map for no frame"


def build(group: str, name: str, **settings):
    """The registered plugin ``group``/``name`` with its default config, ``settings`` replaced."""
    spec = default_registry().get(group, name)
    return default_registry().build(group, name, replace(spec.config(), **settings))


def tracked_map(num_frames: int = 60) -> tuple[KeyframeMap, list[int]]:
    """A keyframe map filled by the ground-truth tracker over the small sequence."""
    frames, ds = small_sequence()
    tracker = build("tracker", "groundtruth")
    kmap = KeyframeMap()
    tracker.start(ds.rig, kmap)
    ids = []
    for frame in frames[:num_frames]:
        ids += [kf.keyframe_id for kf in tracker.track(frame).keyframes()]
    tracker.finish()
    return kmap, ids



def window_with_sources(num_sources: int = 4, reference: int = -1) -> KeyframeWindow:
    """A reference keyframe (``reference``: its place among the keyframes, the last by
    default) with its nearest earlier keyframes as sources."""
    kmap, ids = tracked_map()
    k = reference % len(ids)
    return KeyframeWindow(kmap.get(ids[k]), tuple(kmap.get(i) for i in ids[max(0, k - num_sources):k]))


def abs_rel(depth: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    """Mean absolute relative error of ``depth`` against ``gt`` over ``mask``."""
    return float(np.mean(np.abs(depth[mask] - gt[mask]) / gt[mask]))


def sparse_depth(ref: Keyframe) -> np.ndarray:
    """The sparse depth map of ``ref``'s landmark observations (the completer's input)."""
    from smapkit.core.geometry import sparse_depth_map

    return sparse_depth_map(ref.observations, ref.camera)


def completer_scores(instance: DepthCompleter, ref: Keyframe) -> tuple[DepthPrior, float, float]:
    """``instance``'s prior for ``ref``, its mean absolute error (m) against the ground truth,
    and that of the constant prior: the median of the sparse points everywhere."""
    sparse = sparse_depth(ref)
    assert (sparse > 0).sum() >= 10  # there are points to complete
    prior = instance.complete(ref.image, sparse, ref.camera)
    valid = ref.gt_depth > 0
    err = float(np.abs(prior.depth[valid] - ref.gt_depth[valid]).mean())
    constant = float(np.abs(np.median(sparse[sparse > 0]) - ref.gt_depth[valid]).mean())
    return prior, err, constant


def mvs_scores(instance: MVSNet, window: KeyframeWindow,
               completer: DepthCompleter | None = None) -> tuple[DepthPrediction, DepthPrior, dict]:
    """``instance``'s prediction for ``window`` (handed over without ground truth) given the
    prior of ``completer`` (default: for a network declaring ``requires_decoder_features``
    the first installed completer declaring ``provides_decoder_features``, else
    ``completer=interp``), the prior, and the scores against the reference's ground truth on
    the pixels both predicted and true: ``abs_rel``, ``median_rel``, ``prior_abs_rel`` (the
    prior on the same pixels) and ``coverage`` (their share of the image)."""
    ref = window.reference
    if completer is None:
        completer = build("completer", _completer_for(instance))
    prior = completer.complete(ref.image, sparse_depth(ref), ref.camera)
    pred = instance.predict(without_ground_truth(window), prior)
    assert pred.depth.shape == (ref.camera.height, ref.camera.width) and pred.depth.dtype == np.float32
    assert np.isfinite(pred.depth).all() and (pred.depth >= 0).all()
    gt = ref.gt_depth
    valid = (pred.depth > 0) & (gt > 0)
    scores = {"coverage": float(valid.mean())}
    if valid.any():
        scores.update(abs_rel=abs_rel(pred.depth, gt, valid), prior_abs_rel=abs_rel(prior.depth, gt, valid),
                      median_rel=float(np.median(np.abs(pred.depth[valid] - gt[valid]) / gt[valid])))
    return pred, prior, scores


def _completer_for(mvs: MVSNet) -> str:
    """The completer whose prior the suite gives ``mvs``."""
    if not declared(mvs, MVSNet, "requires_decoder_features"):
        return "interp"
    providers = default_registry().declaring("completer", "provides_decoder_features")
    if not providers:
        raise AssertionError("the MVS declares requires_decoder_features, but no installed completer "
                             "declares provides_decoder_features")
    return providers[0]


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

    @staticmethod
    def handed(instance: Tracker, frames) -> list[Frame]:
        """The frames as the suite hands them to ``instance``: without ground truth, unless it
        declares ``reads_ground_truth = True`` (an oracle such as ``tracker=groundtruth``)."""
        return [handed_to(instance, f) for f in frames]

    def test_one_pose_per_frame_and_keyframes_in_map(self, instance: Tracker):
        frames, ds = small_sequence()
        kmap = KeyframeMap()
        instance.start(ds.rig, kmap)
        results = [instance.track(f) for f in self.handed(instance, frames[:40])]
        instance.finish()
        assert [r.frame_index for r in results] == [f.index for f in frames[:40]]
        reach = declared(instance, Tracker, "recovers_frames")
        for i, res in enumerate(results):   # recovered: earlier frames, oldest first, within reach
            back = [i - (res.frame_index - r.frame_index) for r in res.recovered]
            assert all(0 <= b < i and i - b <= reach for b in back) and back == sorted(set(back)), \
                f"frame {res.frame_index} recovers frames {[r.frame_index for r in res.recovered]} (reach {reach})"
        poses = np.stack([r.world_T_cam for r in per_frame(results)])
        assert poses.shape == (40, 4, 4) and np.isfinite(poses).all()
        assert np.allclose(poses[:, 3], [0, 0, 0, 1])
        kf_ids = [kf.keyframe_id for r in results for kf in r.keyframes()]
        assert len(kf_ids) >= 2 and kmap.ids() == kf_ids

    max_ate_m = 0.05  # on the 3 s, easy-motion small sequence (the tracked part must move > 0.1 m)

    def test_poses_lie_near_the_ground_truth(self, instance: Tracker):
        from smapkit.evaluation.trajectory import ate

        if not declared(instance, Tracker, "claims_accuracy"):
            pytest.skip(f"tracker={self.plugin} declares claims_accuracy = False")
        frames, ds = small_sequence()
        kmap = KeyframeMap()
        instance.start(ds.rig, kmap)
        results = [instance.track(f) for f in self.handed(instance, frames)]
        instance.finish()
        ok = [r for r in per_frame(results) if r.ok]
        assert len(ok) >= 10, f"only {len(ok)} of {len(results)} frames tracked (ok=True)"
        ts = np.array([r.timestamp_ns for r in ok], np.int64)
        est = np.stack([r.world_T_cam for r in ok])
        by_ts = {f.timestamp_ns: f.gt_world_T_cam for f in frames}
        gt_ts = np.array(sorted(by_ts), np.int64)
        gt = np.stack([by_ts[t] for t in gt_ts])
        seen = np.stack([by_ts[t] for t in ts])
        travel = np.linalg.norm(np.diff(seen[:, :3, 3], axis=0), axis=1).sum()
        assert travel > 2 * self.max_ate_m  # the check can tell a moving camera from a still one
        up_to_scale = declared(instance, Tracker, "trajectory_align") == "sim3" or \
            not declared(instance, Tracker, "scale_observable")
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
    #: a prior's mean absolute error must stay below this share of the constant prior's (the
    #: median of the sparse points everywhere: 0.637 m on the suite's keyframe). Measured there:
    #: completer=interp 0.379 m (0.60), completer=spa 0.236 m (0.37); the zero prior 3.04 m (4.8)
    max_error_vs_constant = 0.8

    def test_prior_is_dense_float_depth_of_the_image_size(self, instance: DepthCompleter):
        ref = window_with_sources().reference
        sparse = sparse_depth(ref)
        prior = instance.complete(ref.image, sparse, ref.camera)
        assert prior.depth.shape == sparse.shape and prior.depth.dtype == np.float32
        assert np.isfinite(prior.depth).all() and (prior.depth >= 0).all()

    def test_prior_beats_a_constant_prior(self, instance: DepthCompleter):
        """Mean absolute error against the ground truth below ``max_error_vs_constant`` of the
        constant prior's; a completer declaring ``gives_prior = False`` must return zeros instead."""
        prior, err, constant = completer_scores(instance, window_with_sources().reference)
        if not declared(instance, DepthCompleter, "gives_prior"):
            assert not prior.depth.any(), f"completer={self.plugin} declares gives_prior = False"
            return
        assert err < self.max_error_vs_constant * constant, \
            f"mean error {err:.3f} m, the constant median prior's {constant:.3f} m"


class MVSNetSuite(_Suite):
    group = "mvs"
    max_median_rel_error = 0.25
    #: AbsRel must stay below this share of the prior's on the same pixels. Measured on the suite's
    #: keyframe: planesweep 0.064 vs its interp prior 0.126 (0.50), spa 0.061 vs its spa prior 0.084
    #: (0.73), simplerecon 0.089 vs the interp prior 0.127 (0.70); on the three keyframes before it
    #: 0.43-0.59, 0.63-0.67 and 0.60-0.82. The prior itself scores 1.0, median(prior) everywhere 1.6
    max_error_vs_prior = 0.85
    #: with ``claims_accuracy = False`` (a baseline made from the prior): at most this share
    max_error_vs_prior_declared = 1.02

    def test_depth_beats_the_prior_it_is_given(self, instance: MVSNet):
        """Valid on over 20 % of the image, median relative error below ``max_median_rel_error``
        and AbsRel below ``max_error_vs_prior`` of the prior's (``claims_accuracy = False``:
        below ``max_error_vs_prior_declared``, i.e. no worse than the prior)."""
        _, _, scores = mvs_scores(instance, window_with_sources())
        assert scores["coverage"] > 0.2, f"depth on {scores['coverage']:.0%} of the image"
        assert scores["median_rel"] < self.max_median_rel_error
        claims = declared(instance, MVSNet, "claims_accuracy")
        limit = self.max_error_vs_prior if claims else self.max_error_vs_prior_declared
        assert scores["abs_rel"] < limit * scores["prior_abs_rel"], \
            (f"AbsRel {scores['abs_rel']:.4f}, the prior's {scores['prior_abs_rel']:.4f} (limit {limit} x)"
             + ("" if claims else f"; mvs={self.plugin} declares claims_accuracy = False"))


class FuserSuite(_Suite):
    group = "fuser"
    #: the mesh against the back-projected ground-truth depth of the fused views (20 000 points
    #: sampled on it, 5 cm threshold). Measured: open3d F 0.947, accuracy 0.018 m, completeness
    #: 0.024 m; torch_tsdf 0.945, 0.019 m, 0.024 m; the open3d mesh moved by 0.3 m: F 0.55
    min_fscore = 0.85
    max_accuracy_m = 0.04
    max_completeness_m = 0.05

    def test_fused_ground_truth_depth_gives_a_coloured_surface(self, instance: Fuser):
        from smapkit.evaluation.mesh import evaluate_mesh
        from smapkit.core.geometry import backproject, transform_points

        frames, _ = small_sequence()
        views = frames[::8][:5]
        for f in views:
            instance.integrate(f.gt_depth, f.image, f.camera, f.gt_world_T_cam)
        mesh = instance.extract_mesh()
        assert len(mesh.triangles) > 100
        assert mesh.vertex_colors is not None and mesh.vertex_colors.min() >= 0 and mesh.vertex_colors.max() <= 1
        surface = np.concatenate([transform_points(f.gt_world_T_cam, backproject(f.gt_depth, f.camera)[f.gt_depth.ravel() > 0])
                                  for f in views])
        m = evaluate_mesh(mesh, surface, n_samples=20_000, rng=0)
        assert m["fscore"] > self.min_fscore and m["accuracy_m"] < self.max_accuracy_m and \
            m["completeness_m"] < self.max_completeness_m, \
            f"mesh F {m['fscore']:.3f}, accuracy {m['accuracy_m']:.3f} m, completeness {m['completeness_m']:.3f} m"
        f = views[len(views) // 2]
        rendered = instance.render_depth(f.camera, f.gt_world_T_cam)
        both = (rendered > 0) & (f.gt_depth > 0)
        assert both.mean() > 0.5
        assert np.median(np.abs(rendered[both] - f.gt_depth[both])) < 0.05


SUITES = {"tracker": TrackerSuite, "keyframes": KeyframeSelectorSuite, "completer": DepthCompleterSuite,
          "mvs": MVSNetSuite, "fuser": FuserSuite}
