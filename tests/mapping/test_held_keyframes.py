"""Provisional keyframes (smapkit/mapping/steps.py ``StageSteps.fuse_settled``): a tracker adds
keyframes whose poses it will correct; their depth is predicted at once, fused once settled,
at the corrected poses, with the depth rescaled by the window's baseline change."""
import dataclasses

import numpy as np
import pytest

from smapkit.core.interfaces import KeyframeMap, MVSNet
from smapkit.core.types import DepthPrediction
from smapkit.mapping.final_poses import window_scale
from smapkit.mapping.pipeline import Pipeline
from smapkit.testing import SmallSequenceReplay, build, small_sequence

START_SCALE = 0.9   # the provisional poses: 10 % too close to the first keyframe


class _PoseScaledMVS(MVSNet):
    """The true depth times the window's baselines over the true ones: what stereo gives from
    the poses it is handed."""

    def predict(self, window, prior):
        frames, _ = small_sequence()
        views = (window.reference, *window.sources)
        given = np.stack([k.world_T_cam for k in views])
        true = np.stack([frames[k.frame_index].gt_world_T_cam for k in views])
        depth = frames[window.reference.frame_index].gt_depth * window_scale(true, given)
        return DepthPrediction(depth.astype(np.float32))


class _StartsAtTheWrongScale:
    """Ground-truth keyframes; those before frame ``settle_at`` go to the map provisional, at
    poses scaled by ``START_SCALE`` about the first keyframe, and at that frame they move to
    the truth and are settled (never, with ``settle_at=None``)."""

    def __init__(self, settle_at: int | None = 20):
        self.inner, self.settle_at = build("tracker", "groundtruth"), settle_at
        self.map, self.early, self.origin = None, [], None

    def start(self, rig, keyframe_map):
        self.map = keyframe_map
        self.inner.start(rig, KeyframeMap(keep_ground_truth=False))

    def finish(self):
        self.inner.finish()

    def track(self, frame):
        frames, _ = small_sequence()
        res = self.inner.track(frames[frame.index])
        for kf in res.keyframes():
            if self.settle_at is not None and frame.index >= self.settle_at:
                self.map.add(kf)
                continue
            if self.origin is None:
                self.origin = kf.world_T_cam[:3, 3].copy()
            scaled = kf.world_T_cam.copy()
            scaled[:3, 3] = self.origin + START_SCALE * (scaled[:3, 3] - self.origin)
            self.map.add(dataclasses.replace(kf, world_T_cam=scaled), provisional=True)
            self.early.append((kf.keyframe_id, kf.world_T_cam))
        if frame.index == self.settle_at:
            for keyframe_id, true in self.early:
                self.map.update_pose(keyframe_id, true)
            self.map.settle([k for k, _ in self.early])
        return res


def _run(parallel: bool, tracker=None, mvs=None):
    return Pipeline(SmallSequenceReplay(60), tracker or build("tracker", "groundtruth"), build("keyframes", "penalty"),
                    build("completer", "interp"), mvs or _PoseScaledMVS(), build("fuser", "open3d"),
                    parallel=parallel, queue_size=2).run()


@pytest.fixture(scope="module")
def reference():
    return _run(False)


def test_the_map_settles_provisional_keyframes():
    from smapkit.core.types import Keyframe, Observations, PinholeCamera

    kmap = KeyframeMap()
    cam = PinholeCamera(8, 6, 5.0, 5.0, 4.0, 3.0)
    for i in range(3):
        kmap.add(Keyframe(i, i, i, None, cam, np.eye(4), Observations.empty()), provisional=i > 0)
    assert [kmap.is_provisional(i) for i in range(3)] == [False, True, True]
    kmap.settle([1])
    assert [kmap.is_provisional(i) for i in range(3)] == [False, False, True]
    kmap.settle()
    assert not kmap.is_provisional(2)


@pytest.mark.parametrize("parallel", [False, True])
def test_provisional_keyframes_are_fused_once_settled_at_their_poses_then_with_rescaled_depth(parallel, reference):
    tracker = _StartsAtTheWrongScale(20)
    res = _run(parallel, tracker)
    early = [m for m in res.mapped if m.keyframe.frame_index < 20]
    # sequential: every early keyframe is predicted before frame 20 settles it; in parallel the
    # tracker may settle some before their window is taken (then they are not held)
    held = res.held.get("keyframes", 0)
    assert early and (held == len(early) if not parallel else held <= len(early))
    if held:
        assert res.held.get("scale_rejected", 0) == 0
        assert res.held["scale_min"] == pytest.approx(1 / START_SCALE, abs=2e-4)
        assert res.held["scale_max"] == pytest.approx(1 / START_SCALE, abs=2e-4)
    expected = {m.keyframe.keyframe_id: m for m in reference.mapped}
    assert sorted(m.keyframe.keyframe_id for m in res.mapped) == sorted(expected)
    for m in res.mapped:   # every keyframe as if it had been posed right from the start
        e = expected[m.keyframe.keyframe_id]
        np.testing.assert_allclose(m.keyframe.world_T_cam, e.keyframe.world_T_cam, atol=1e-9)
        np.testing.assert_allclose(m.prediction.depth, e.prediction.depth, rtol=1e-4)
    assert len(res.latency_late_s) == held and len(res.latency_s) == len(res.mapped) - held
    for m in res.mapped:   # the poses the (rescaled) depth belongs to: a final re-fusion scales from them
        np.testing.assert_allclose(m.window_poses[0], m.keyframe.world_T_cam, atol=1e-9)
    assert abs(len(res.mesh.vertices) - len(reference.mesh.vertices)) <= 0.01 * len(reference.mesh.vertices)


def test_keyframes_never_settled_are_fused_at_the_end_as_they_are():
    res = _run(True, _StartsAtTheWrongScale(None))
    assert res.mapped and res.held["keyframes"] == len(res.mapped)
    assert res.held["scale_min"] == res.held["scale_max"] == 1.0
