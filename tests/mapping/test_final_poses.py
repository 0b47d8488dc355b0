"""Re-fusion at the final poses (smapkit/mapping/final_poses.py): the window's scale change, the
map fused again with scaled depth, and the pipeline's ``refusion`` option end to end."""
from __future__ import annotations

import numpy as np
import pytest

from smapkit.core.geometry import make_pose, so3_exp
from smapkit.core.types import DepthPrediction, Keyframe, Observations, PinholeCamera
from smapkit.mapping.pipeline import Pipeline
from smapkit.mapping.final_poses import RefusionSettings, pose_change, refuse_at_final_poses, window_scale
from smapkit.mapping.results import MappedKeyframe
from smapkit.testing import SmallSequenceReplay, build

from .conftest import GrowsAtTheEnd

CAM = PinholeCamera(64, 48, 50.0, 50.0, 31.5, 23.5)


def _poses(scale: float, n: int = 3) -> np.ndarray:
    """(n, 4, 4) cameras along x, 10 cm apart (times ``scale``), looking along +z."""
    return np.stack([make_pose(np.eye(3), [0.1 * k * scale, 0.0, 0.0]) for k in range(n)])


def test_the_window_scale_is_the_baselines_ratio():
    assert window_scale(_poses(0.9), _poses(1.0)) == pytest.approx(1 / 0.9)
    turned = np.stack([make_pose(so3_exp([0.0, 0.3, 0.0]), p[:3, 3] * 1.05) for p in _poses(1.0)])
    assert window_scale(_poses(1.0), turned) == pytest.approx(1.05)   # a rotation is no scale change
    assert window_scale(_poses(1.0)[:1], _poses(2.0)[:1]) == 1.0       # no sources
    assert window_scale(None, _poses(1.0)) == 1.0
    assert window_scale(_poses(0.04), _poses(1.0)) == 1.0              # baselines under 1 cm carry no scale
    assert pose_change(_poses(1.0)[1], _poses(1.2)[1]) == pytest.approx((0.02, 0.0))


def _mapped(k: int, scale: float, depth_m: float) -> MappedKeyframe:
    """Keyframe ``k`` of a window of 3, fused at the poses scaled by ``scale`` with a flat depth."""
    poses = _poses(scale)
    kf = Keyframe(k, k, k, np.full((CAM.height, CAM.width, 3), 200, np.uint8), CAM, poses[k], Observations.empty())
    sources = tuple(j for j in range(3) if j != k)
    window = np.stack([poses[k], *(poses[j] for j in sources)])
    depth = np.full((CAM.height, CAM.width), depth_m, np.float32)
    return MappedKeyframe(kf, sources, None, None, DepthPrediction(depth), window_poses=window)


def test_a_window_posed_small_is_fused_again_at_its_final_poses_with_its_depth_scaled():
    """Three views of a wall 2 m away, posed 10 % small (so their depth came out 1.8 m): fused
    again at the true poses, the depth is 2 m, and the wall is where it is."""
    fuser = build("fuser", "torch_tsdf")
    mapped = [_mapped(k, 0.9, 1.8) for k in range(3)]
    for m in mapped:
        fuser.integrate(m.prediction.depth, m.keyframe.image, CAM, m.keyframe.world_T_cam)
    final = _poses(1.0)
    before = fuser.render_depth(CAM, final[1])
    out, stats = refuse_at_final_poses(mapped, fuser, lambda k: final[k])
    after = fuser.render_depth(CAM, final[1])
    assert np.median(before[before > 0]) == pytest.approx(1.8, abs=0.02)
    assert np.median(after[after > 0]) == pytest.approx(2.0, abs=0.02)
    assert stats["moved"] == 2 and stats["keyframes"] == 3      # the first camera stays at the origin
    assert stats["scale_min"] == stats["scale_max"] == pytest.approx(1 / 0.9, rel=1e-4)
    for m, T in zip(out, final):                                 # the records say what was fused
        np.testing.assert_allclose(m.keyframe.world_T_cam, T)
        assert float(m.prediction.depth.mean()) == pytest.approx(2.0, rel=1e-4)


def test_nothing_moved_nothing_fused_again_and_a_wild_scale_is_not_applied():
    fuser = build("fuser", "torch_tsdf")
    mapped = [_mapped(k, 1.0, 2.0) for k in range(3)]
    for m in mapped:
        fuser.integrate(m.prediction.depth, m.keyframe.image, CAM, m.keyframe.world_T_cam)
    out, stats = refuse_at_final_poses(mapped, fuser, lambda k: _poses(1.0)[k])
    assert out is mapped and stats["moved"] == 0 and fuser.integrated == 3
    out, stats = refuse_at_final_poses(mapped, fuser, lambda k: _poses(3.0)[k],
                                       RefusionSettings(max_scale_change=1.5))
    assert stats["scale_rejected"] == 3 and stats["scale_min"] == stats["scale_max"] == 1.0
    assert fuser.integrated == 3 and all(float(m.prediction.depth.mean()) == 2.0 for m in out)


def test_the_pipeline_fuses_again_what_moved_after_fusion():
    """Sequential, so that every keyframe is fused before the tracker's flush moves it."""
    tracker = GrowsAtTheEnd(build("tracker", "groundtruth").config)
    fusers = {}

    def run(refusion):
        # the paper's wide band, so that the small replay's sparse plane-sweep depth leaves a surface
        # to compare whatever the default truncation is
        fusers[refusion is None] = fuser = build("fuser", "open3d", sdf_trunc=0.15)
        return Pipeline(SmallSequenceReplay(40), tracker, build("keyframes", "penalty"), build("completer", "interp"),
                        build("mvs", "planesweep"), fuser, parallel=False, refusion=refusion).run()

    kept, again = run(None), run(RefusionSettings())
    assert not kept.refusion and again.refusion["moved"] == len(again.mapped) >= 3
    assert again.refusion["scale_min"] == pytest.approx(1.1, abs=0.01)
    assert again.refusion["scale_max"] == pytest.approx(1.1, abs=0.01)
    assert all(m.keyframe.image is None and m.prediction.confidence is None for m in again.mapped)   # dropped after
    for a, b in zip(kept.mapped, again.mapped):     # the records hold the depth and pose fused again
        valid = a.prediction.depth > 0
        np.testing.assert_allclose(b.prediction.depth[valid], 1.1 * a.prediction.depth[valid], rtol=0.011)
        np.testing.assert_allclose(b.keyframe.world_T_cam, tracker.keyframe_map.get(b.keyframe.keyframe_id).world_T_cam)
    last_kept, last = kept.mapped[-1].keyframe, again.mapped[-1].keyframe
    seen = fusers[True].render_depth(last_kept.camera, last_kept.world_T_cam)
    grown = fusers[False].render_depth(last.camera, last.world_T_cam)   # the map seen from the final pose
    both = (seen > 0) & (grown > 0) & (seen < 4.0)
    assert both.mean() > 0.3
    assert np.median(grown[both] / seen[both]) == pytest.approx(1.1, abs=0.02)    # the map grew with the poses


def test_the_trajectory_moves_with_its_keyframes_corrections_between_the_first_and_the_last():
    from smapkit.mapping.final_poses import correct_trajectory

    ts = [100 * i for i in range(7)]
    rows = [make_pose(np.eye(3), [0.1 * i, 0.0, 0.0]) for i in range(7)]
    ok = [True] * 6 + [False]
    before = [r.copy() for r in rows]
    keyframes = [(100, make_pose(np.eye(3), [0.1, 0.02, 0.0])), (500, make_pose(np.eye(3), [0.5, 0.06, 0.0])),
                 (600, make_pose(np.eye(3), [9.0, 9.0, 9.0]))]    # its frame is not ok: no anchor
    assert correct_trajectory(ts, rows, ok, keyframes) == 5        # rows 1-5
    np.testing.assert_allclose(rows[1], keyframes[0][1])           # a keyframe's row is its map pose
    np.testing.assert_allclose(rows[5], keyframes[1][1])
    assert rows[3][1, 3] == pytest.approx(0.04)                    # half way: half of each correction
    for i in (0, 6):                                               # outside the keyframes: as tracked
        np.testing.assert_array_equal(rows[i], before[i])
    still = [r.copy() for r in before]
    assert correct_trajectory(ts, still, ok, [(100, before[1]), (500, before[5])]) == 0
    assert all(np.array_equal(a, b) for a, b in zip(still, before))


def test_the_pipeline_writes_the_keyframes_final_poses_into_the_trajectory():
    tracker = GrowsAtTheEnd(build("tracker", "groundtruth").config)
    result = Pipeline(SmallSequenceReplay(40), tracker, build("keyframes", "penalty"), build("completer", "interp"),
                      build("mvs", "planesweep"), build("fuser", "open3d"), parallel=False,
                      final_trajectory=True).run()
    kmap = tracker.keyframe_map
    row_of = {t: i for i, t in enumerate(result.timestamps_ns)}
    finals = [kmap.get(k) for k in kmap.ids()]
    assert result.frames_corrected == row_of[finals[-1].timestamp_ns] - row_of[finals[0].timestamp_ns] + 1
    for kf in finals:
        np.testing.assert_allclose(result.world_T_cam[row_of[kf.timestamp_ns]], kf.world_T_cam, atol=1e-9)
