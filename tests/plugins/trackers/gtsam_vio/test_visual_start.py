"""gtsam_vio's visual start (``tracker.visual_start``): up-to-scale poses before the
visual-inertial start, moved into the metric frame at the start or taken back."""
import dataclasses

import numpy as np
import pytest

from smapkit.core.interfaces import KeyframeMap
from smapkit.core.types import per_frame
from smapkit.testing import small_sequence
from smapkit_plugins.trackers.gtsam_vio.poses import make_T, similarity_from_poses, similarity_moved
from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioConfig, GtsamVioTracker

START_2S = GtsamVioConfig(init_min_span_s=2.0, init_keyframes=10, refine_after_s=[])
"""A 2 s visual-inertial start on a 6 s sequence; the visual start poses from about 1 s on."""


def _rotation(axis, deg):
    from smapkit.core.geometry import so3_exp
    axis = np.asarray(axis, np.float64)
    return so3_exp(np.radians(deg) * axis / np.linalg.norm(axis))


def test_similarity_from_poses_recovers_a_similarity_even_from_positions_on_a_line():
    rng = np.random.default_rng(3)
    R, t, s = _rotation([0.3, -1.0, 0.5], 40.0), np.array([0.4, -1.2, 2.0]), 0.37
    src = np.stack([make_T(_rotation(rng.normal(size=3), 20.0 * i), [0.1 * i, 0.0, 0.0]) for i in range(6)])
    dst = np.stack([similarity_moved(T, R, t, s) for T in src])
    R_fit, t_fit, s_fit, residual = similarity_from_poses(src, dst)
    assert np.allclose(R_fit, R, atol=1e-9) and np.allclose(t_fit, t, atol=1e-9) and s_fit == pytest.approx(s)
    assert residual < 1e-9
    noisy = dst.copy()
    noisy[:, :3, 3] += rng.normal(scale=0.01, size=(6, 3))
    assert 0.0 < similarity_from_poses(src, noisy)[3] < 0.2
    mirrored = dst.copy()
    mirrored[:, :3, 3] = 2 * dst[:, :3, 3].mean(0) - dst[:, :3, 3]     # the path run backwards: no positive scale
    assert similarity_from_poses(src, mirrored) is None


def _run(config, frames, rig):
    tracker = GtsamVioTracker(config)
    tracker.start(rig, KeyframeMap())
    results = [tracker.track(f) for f in frames]
    flushed = tracker.flush()
    tracker.finish()
    return tracker, results, flushed


@pytest.fixture(scope="module")
def six_seconds():
    return small_sequence(width=320, height=240, duration_s=6.0)


@pytest.fixture(scope="module")
def started(six_seconds):
    frames, ds = six_seconds
    return (frames, *_run(START_2S, frames, ds.rig))


def test_frames_before_the_start_are_posed_at_once_then_again_in_the_metric_frame(started):
    from smapkit.evaluation.trajectory import ate

    frames, tracker, results, _ = started
    stats = tracker.stats()
    start = stats["initialised_at_frame"]
    live_first = next(r.frame_index for r in results if r.ok)
    assert 0 < live_first < start - 10 and stats["visual_start_at_frame"] == live_first
    before = [r.frame_index for r in results[:start] if r.ok]
    assert stats["visual_start_frames"] == len(before) == start - live_first
    at_start = results[start]
    assert at_start.ok and [r.frame_index for r in at_start.recovered] == before
    assert all(r.ok for r in at_start.recovered) and stats["visual_start_taken_back"] == 0
    # in the metric frame: the whole trajectory (those frames included) lies on the ground truth
    final = [r for r in per_frame(results) if r.ok]
    assert final[0].frame_index == live_first and len(final) == len(frames) - live_first
    ts = np.array([r.timestamp_ns for r in final], np.int64)
    est = np.stack([r.world_T_cam for r in final])
    gt = np.stack([frames[r.frame_index].gt_world_T_cam for r in final])
    assert ate(ts, est, ts, gt, align="se3")["ate_rmse_m"] < 0.06
    gap = np.linalg.norm(at_start.recovered[-1].world_T_cam[:3, 3] - at_start.world_T_cam[:3, 3])
    assert gap < 0.05          # the recovered path joins the metric one (20 Hz, under 1 m/s)
    assert stats["frames_not_ok"] == sum(not r.ok for r in per_frame(results))


def test_poses_that_do_not_fit_the_start_window_are_taken_back(six_seconds):
    frames, ds = six_seconds
    tracker, results, _ = _run(dataclasses.replace(START_2S, visual_start_max_residual=0.0), frames, ds.rig)
    stats = tracker.stats()
    start = stats["initialised_at_frame"]
    live = [r.frame_index for r in results[:start] if r.ok]
    assert live and stats["visual_start_taken_back"] == len(live)
    assert all(not r.ok for r in results[start].recovered) and [r.frame_index for r in results[start].recovered] == live
    final = per_frame(results)
    assert next(r.frame_index for r in final if r.ok) == start
    assert stats["frames_not_ok"] == sum(not r.ok for r in final)


def test_a_run_that_never_starts_keeps_no_pose_and_the_reach_is_kept():
    """The default 4 s start never comes in 40 frames (2 s): the visual start's poses are
    taken back as they would leave the reach (8 frames here), the rest at the flush."""
    frames, ds = small_sequence()
    tracker, results, flushed = _run(GtsamVioConfig(recover_max_frames=8), frames[:40], ds.rig)
    stats = tracker.stats()
    assert stats["initialisations"] == 0 and stats["visual_start_frames"] > 10
    assert tracker.recovers_frames == 8
    for res in results:
        assert all(0 < res.frame_index - r.frame_index <= 8 and not r.ok for r in res.recovered)
    assert flushed and all(not r.ok for r in flushed)
    final = {r.frame_index: r.ok for r in per_frame(results)} | {r.frame_index: r.ok for r in flushed}
    assert not any(final.values())
    assert stats["frames_not_ok"] == len(frames[:40]) == stats["visual_start_taken_back"] + \
        sum(not r.ok for r in results)


def test_off_it_is_the_visual_inertial_start_alone(six_seconds):
    frames, ds = six_seconds
    tracker, results, _ = _run(dataclasses.replace(START_2S, visual_start=False), frames, ds.rig)
    stats = tracker.stats()
    assert next(r.frame_index for r in results if r.ok) == stats["initialised_at_frame"]
    assert stats["visual_start_frames"] == 0 and stats["visual_start_at_frame"] == -1


def test_a_history_refinement_poses_the_start_window_again_and_counts_it_once(six_seconds):
    frames, ds = six_seconds
    config = dataclasses.replace(START_2S, refine_after_s=[1.5], refine_min_history_s=3.0, refine_max_scale_change=10.0)
    tracker, results, _ = _run(config, frames, ds.rig)
    stats = tracker.stats()
    assert stats.get("refinements") == 1
    start = stats["initialised_at_frame"]
    visual = {r.frame_index for r in results[start].recovered if r.ok}
    refined = next(r for r in results[start + 1:] if r.recovered)
    again = {r.frame_index for r in refined.recovered}
    assert visual & again and all(r.ok for r in refined.recovered)
    assert len(again) == len(refined.recovered)           # each frame once
    final = per_frame(results)
    assert stats["frames_not_ok"] == sum(not r.ok for r in final)
    assert next(r.frame_index for r in final if r.ok) <= stats["visual_start_at_frame"]   # the window reaches back


def test_a_failed_start_attempt_keeps_the_visual_start_pose_of_its_frame(six_seconds):
    """A GTSAM error in a start attempt (the shared handheld recording's frame 168 with a -47 ms
    offset) resets the visual-inertial start, not the visual start's pose of that frame."""
    frames, ds = six_seconds
    tracker = GtsamVioTracker(START_2S)
    tracker.start(ds.rig, KeyframeMap())
    initialise = tracker._initialise

    def failing(frame, *args):
        if frame.index == 35:
            raise RuntimeError("Indeterminate linear system detected while working near variable")
        return initialise(frame, *args)

    tracker._initialise = failing
    results = [tracker.track(f) for f in frames[:40]]
    assert results[34].ok and results[35].ok and results[36].ok
    assert tracker.stats()["backend_failures"] == 1
    assert tracker.stats()["frames_not_ok"] == sum(not r.ok for r in results)


def test_the_visual_start_triangulates_at_its_own_ray_angle(six_seconds):
    """``visual_start_min_ray_angle_deg`` reaches the visual start's tracker, not the VIO's; a
    lower angle makes more landmarks from the same tracks in the first keyframes."""
    frames, ds = six_seconds
    landmarks = {}
    for angle in (0.4, 3.0):
        config = dataclasses.replace(START_2S, visual_start_min_ray_angle_deg=angle)
        tracker = GtsamVioTracker(config)
        tracker.start(ds.rig, KeyframeMap())
        assert tracker.visual.tracker.config.min_ray_angle_deg == angle
        assert tracker.config.min_ray_angle_deg == GtsamVioConfig().min_ray_angle_deg
        for f in frames[:30]:
            tracker.track(f)
        landmarks[angle] = len(tracker.visual.tracker.backend.landmark_ids())
    assert landmarks[0.4] > landmarks[3.0]
