"""The history batch (``history.refine_history``) and the tracker's refinement (``refine.py``)."""
import dataclasses

import numpy as np
import pytest

from smapkit.testing import small_sequence
from smapkit_plugins.trackers.gtsam_vio.backend import Backend, BackendConfig, State
from smapkit_plugins.trackers.gtsam_vio.frontend import KeyframeTracks
from smapkit_plugins.trackers.gtsam_vio.history import refine_history
from smapkit_plugins.trackers.gtsam_vio.imu import ImuBuffer, bias, preintegration_params
from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioConfig, GtsamVioTracker


def _rot_x(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], np.float64)


@pytest.fixture(scope="module")
def history():
    """Keyframes every 3rd frame of the 3 s sequence (a noiseless IMU: 3 s of easy motion
    leave the scale and the accelerometer bias too entangled to test to 1 %), exact tracks of
    random points, the ground-truth body states and the IMU buffer."""
    import tempfile
    from pathlib import Path

    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset

    ds = SyntheticDataset(SyntheticConfig(width=160, height=120, duration_s=3.0, imu_noise=False,
                                          cache_dir=str(Path(tempfile.gettempdir()) / "smapkit-test-cache")))
    frames = tuple(ds)
    rig = ds.rig
    cam = rig.camera
    K = cam.K
    imu = ImuBuffer(rig.imu_noise.rate_hz)
    for f in frames:
        imu.add(f.imu)
    imu_T_cam = np.asarray(rig.imu_T_cam, np.float64)
    sel = frames[::3]
    bodies = np.stack([f.gt_world_T_cam @ np.linalg.inv(imu_T_cam) for f in sel])
    t = np.array([f.timestamp_ns for f in sel], np.int64)
    vel = np.gradient(bodies[:, :3, 3], t * 1e-9, axis=0)
    rng = np.random.default_rng(0)
    centre = bodies[:, :3, 3].mean(0)
    points = centre + rng.uniform(-3, 3, (2000, 3))
    kfs = []
    for i, f in enumerate(sel):
        c_T_w = np.linalg.inv(f.gt_world_T_cam)
        p = points @ c_T_w[:3, :3].T + c_T_w[:3, 3]
        uv = p[:, :2] / np.maximum(p[:, 2:3], 1e-9) @ K[:2, :2].T + K[:2, 2]
        vis = (p[:, 2] > 0.2) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        ids = np.flatnonzero(vis)
        kfs.append(KeyframeTracks(i, int(t[i]), ids.astype(np.int64), uv[ids]))
    truth = {i: State(bodies[i], vel[i], bias()) for i in range(len(sel))}
    params = preintegration_params(rig.imu_noise, rig.gravity_world)
    pixel_noise = Backend(BackendConfig(), cam, imu_T_cam).pixel_noise
    return kfs, truth, imu, params, K, imu_T_cam, pixel_noise


def _similar(truth: dict, scale: float, tilt_deg: float) -> dict:
    """``truth`` scaled about its first keyframe and tilted (a wrong gravity direction)."""
    o = truth[0].world_T_body[:3, 3]
    R = _rot_x(tilt_deg)
    out = {}
    for k, st in truth.items():
        T = st.world_T_body.copy()
        T[:3, :3] = R @ T[:3, :3]
        T[:3, 3] = o + scale * (R @ (T[:3, 3] - o))
        out[k] = State(T, scale * (R @ st.velocity), st.bias)
    return out


def _scale_and_tilt(states: dict, truth: dict) -> tuple[float, float]:
    from smapkit.evaluation.trajectory import umeyama_alignment

    P = np.stack([states[k].world_T_body[:3, 3] for k in sorted(truth)])
    G = np.stack([truth[k].world_T_body[:3, 3] for k in sorted(truth)])
    _, _, s = umeyama_alignment(P, G, with_scale=True)
    # tilt: the angle between the estimate's and the truth's "up" in the first body frame
    up_est = states[0].world_T_body[:3, :3].T @ np.array([0, 0, 1.0])
    up_gt = truth[0].world_T_body[:3, :3].T @ np.array([0, 0, 1.0])
    return 1.0 / s, float(np.degrees(np.arccos(np.clip(up_est @ up_gt, -1, 1))))


def test_the_batch_recovers_a_known_scale_and_gravity_direction(history):
    kfs, truth, imu, params, K, imu_T_cam, noise = history
    start = _similar(truth, 0.8, 3.0)
    s0, tilt0 = _scale_and_tilt(start, truth)
    assert abs(s0 - 0.8) < 1e-6 and abs(tilt0 - 3.0) < 0.05     # the perturbation is what it says
    res = refine_history(kfs, start, imu, params, K, imu_T_cam, noise, marginal_kf=kfs[-5].kf_id)
    assert res is not None and len(res.points) > 100
    s, tilt = _scale_and_tilt(res.states, truth)
    # 3 s of easy motion at EuRoC-level IMU noise densities: the scale is found to a few %
    assert abs(s - 1) < 0.03, s
    assert tilt < 0.5, tilt
    # ... and the same from the other side (one basin, not where it started)
    other = refine_history(kfs, _similar(truth, 1.25, -3.0), imu, params, K, imu_T_cam, noise)
    assert abs(_scale_and_tilt(other.states, truth)[0] - s) < 0.01
    # the marginals of the keyframe a window is re-seeded at: positive definite
    for key, size in (("pose", 6), ("velocity", 3), ("bias", 6)):
        C = res.marginals[key]
        assert C.shape == (size, size) and np.all(np.linalg.eigvalsh(C) > 0)


def test_a_looser_tolerance_reaches_the_solver_and_finds_the_same_scale(history, monkeypatch):
    """``tracker.refine_tolerance``: the batch's solves get it, and stopping at a larger relative
    change of the error (1e-2 against 1e-6) leaves the scale within 2 % on 3 s of easy motion."""
    import smapkit_plugins.trackers.gtsam_vio.history as history_module

    kfs, truth, imu, params, K, imu_T_cam, noise = history
    start = _similar(truth, 0.8, 3.0)
    tight = refine_history(kfs, start, imu, params, K, imu_T_cam, noise, tolerance=1e-6)
    asked = []
    lm_params = history_module.lm_params
    monkeypatch.setattr(history_module, "lm_params", lambda *a: asked.append(a[2]) or lm_params(*a))
    loose = refine_history(kfs, start, imu, params, K, imu_T_cam, noise, tolerance=1e-2)
    assert asked and set(asked) == {1e-2}
    s_tight, s_loose = (_scale_and_tilt(r.states, truth)[0] for r in (tight, loose))
    assert abs(s_loose - s_tight) < 0.02, (s_loose, s_tight)
    assert loose.error >= tight.error - 1e-6     # never below the tighter solve's error


def test_the_batch_needs_landmarks(history):
    kfs, truth, imu, params, K, imu_T_cam, noise = history
    few = [KeyframeTracks(k.kf_id, k.t_ns, k.ids[:3], k.uv[:3]) for k in kfs]
    assert refine_history(few, truth, imu, params, K, imu_T_cam, noise) is None


SHORT = GtsamVioConfig(init_kf_parallax_deg=1.0, init_min_span_s=1.0, init_keyframes=10, refine_after_s=[0.6],
                       refine_min_history_s=0.0, refine_max_scale_change=10.0, refine_max_later_scale_change=10.0,
                       refine_early_depth=False, visual_start=False, refine_map_start=False)
"""The mechanics on the 3 s sequence (a history of 1.6 s: too short for an accurate scale), the
keyframes before the refinement deferred (``refine_early_depth`` has its own test), the frames
before the start not ok (``visual_start``: test_visual_start.py)."""


def _run(cfg, frames, rig):
    from smapkit.core.interfaces import KeyframeMap

    tracker = GtsamVioTracker(cfg)
    kmap = KeyframeMap()
    tracker.start(rig, kmap)
    results = [tracker.track(f) for f in frames]
    tracker.finish()
    return tracker, results, kmap


def test_a_refinement_recovers_the_frames_since_the_start_window_and_maps_them_then():
    from smapkit.core.types import per_frame

    frames, ds = small_sequence()
    tracker, results, kmap = _run(SHORT, frames, ds.rig)
    start = next(r for r in results if r.ok)
    refined = [r for r in results if r.recovered and r.frame_index > start.frame_index]
    assert tracker.counts.get("refinements") == 1 and len(refined) == 1, tracker.counts
    at = refined[0]
    # nothing went to the map before the refinement; then the deferred keyframes, in time order
    assert not any(r.keyframes() for r in results if r.frame_index < at.frame_index)
    made = [kf.keyframe_id for r in results for kf in r.keyframes()]
    assert kmap.ids() == made and len([r for r in at.recovered if r.keyframe is not None]) >= 2
    back = [r.frame_index for r in at.recovered]
    assert back == sorted(back) and back[0] < start.frame_index and back[-1] < at.frame_index
    # the start window's keyframes stay out of the map (refine_map_start off)
    assert not any(r.keyframe is not None and r.frame_index < start.frame_index for r in at.recovered)
    assert tracker.recovers_frames == SHORT.recover_max_frames
    # every frame from the window's first keyframe on is posed in the end
    final = per_frame(results)
    ok = [r.frame_index for r in final if r.ok]
    assert ok == list(range(ok[0], len(frames))) and ok[0] <= back[0]
    assert tracker.counts["frames_not_ok"] == len(frames) - len(ok)


def test_refine_map_start_maps_the_start_window_at_the_only_refinement():
    frames, ds = small_sequence()
    tracker, results, kmap = _run(dataclasses.replace(SHORT, refine_map_start=True), frames, ds.rig)
    start = next(r for r in results if r.ok)
    at = next(r for r in results if r.recovered and r.frame_index > start.frame_index)
    early = [r.keyframe.keyframe_id for r in at.recovered if r.keyframe is not None and r.frame_index < start.frame_index]
    assert early and kmap.ids()[:len(early)] == early   # mapped first, oldest first
    assert [kf.keyframe_id for r in results for kf in r.keyframes()] == kmap.ids()


def test_refine_map_start_waits_for_the_second_of_several_refinements():
    """With three refinements the first maps none of the start window's keyframes, the second
    maps them (its poses of the window have settled) before its own deferred keyframes, and the
    third none again."""
    frames, ds = small_sequence()
    cfg = dataclasses.replace(SHORT, refine_after_s=[0.4, 0.8, 1.2], refine_map_start=True)
    tracker, results, kmap = _run(cfg, frames, ds.rig)
    assert tracker.counts.get("refinements") == 3, tracker.counts
    start = next(r for r in results if r.ok)
    first, second, third = [r for r in results if r.recovered and r.frame_index > start.frame_index][:3]

    def early(at):
        return [r.keyframe.keyframe_id for r in at.recovered
                if r.keyframe is not None and r.frame_index < start.frame_index]
    assert not early(first) and early(second) and not early(third)
    made = [kf.keyframe_id for r in results for kf in r.keyframes()]
    assert made == kmap.ids()
    from_second = [r.keyframe.keyframe_id for r in second.recovered if r.keyframe is not None]
    assert from_second[:len(early(second))] == early(second)     # the start window's first, oldest first


def test_refine_defer_map_to_last_maps_nothing_before_the_last_refinement():
    frames, ds = small_sequence()
    cfg = dataclasses.replace(SHORT, refine_after_s=[0.4, 0.8], refine_defer_map_to_last=True)
    tracker, results, kmap = _run(cfg, frames, ds.rig)
    assert tracker.counts.get("refinements") == 2, tracker.counts
    start = next(r for r in results if r.ok)
    first, last = [r for r in results if r.recovered and r.frame_index > start.frame_index][:2]
    assert not any(r.keyframes() for r in results if r.frame_index < last.frame_index)
    assert not any(r.keyframe is not None for r in first.recovered)
    assert any(r.keyframe is not None for r in last.recovered)
    assert [kf.keyframe_id for r in results for kf in r.keyframes()] == kmap.ids()


def test_refine_early_depth_maps_at_once_provisional_and_settles_at_the_refinement():
    from smapkit.core.interfaces import KeyframeMap

    class Watched(KeyframeMap):
        def __init__(self):
            super().__init__()
            self.added, self.settled = {}, []

        def add(self, keyframe, provisional=False):
            self.added[keyframe.keyframe_id] = (frames_done[0], provisional, keyframe.world_T_cam.copy())
            super().add(keyframe, provisional)

        def settle(self, keyframe_ids=None):
            self.settled.append((frames_done[0], list(keyframe_ids)))
            super().settle(keyframe_ids)

    frames, ds = small_sequence()
    frames_done = [0]
    tracker, kmap = GtsamVioTracker(dataclasses.replace(SHORT, refine_early_depth=True)), Watched()
    tracker.start(ds.rig, kmap)
    results = []
    for f in frames:
        results.append(tracker.track(f))
        frames_done[0] += 1
    tracker.finish()
    assert tracker.counts.get("refinements") == 1, tracker.counts
    start = next(r for r in results if r.ok)
    at = next(r for r in results if r.recovered and r.frame_index > start.frame_index)
    early = [k for k, (n, provisional, _) in kmap.added.items() if provisional]
    # mapped as they were made (not deferred), provisional until the refinement settles them
    assert early and all(kmap.added[k][0] <= at.frame_index for k in early)
    assert kmap.settled == [(at.frame_index, early)] and not any(kmap.is_provisional(k) for k in kmap.ids())
    assert all(not provisional for n, provisional, _ in kmap.added.values() if n > at.frame_index)
    moved = [np.linalg.norm(kmap.get(k).world_T_cam[:3, 3] - kmap.added[k][2][:3, 3]) for k in early]
    assert max(moved) > 1e-4                      # the batch moved them before they were settled
    assert [kf.keyframe_id for r in results for kf in r.keyframes()] == kmap.ids()


def test_without_refinement_nothing_is_recovered_or_deferred():
    frames, ds = small_sequence()
    tracker, results, kmap = _run(dataclasses.replace(SHORT, refine_after_s=[]), frames, ds.rig)
    assert tracker.recovers_frames == 0 and not any(r.recovered for r in results)
    assert len(kmap) > 0 and "refinements" not in tracker.counts



def test_a_short_history_is_not_refined_by_default_and_its_keyframes_are_flushed_at_the_end():
    frames, ds = small_sequence()
    cfg = dataclasses.replace(SHORT, refine_min_history_s=GtsamVioConfig.refine_min_history_s,
                              refine_max_scale_change=GtsamVioConfig.refine_max_scale_change)
    tracker, results, kmap = _run(cfg, frames, ds.rig)
    assert "refinements" not in tracker.counts and not any(r.recovered for r in results)
    assert not any(r.keyframes() for r in results)      # held for a refinement that never came
    flushed = tracker.flush()
    assert len(flushed) >= 2 and all(r.ok and r.keyframe is not None for r in flushed)
    assert [r.keyframe.keyframe_id for r in flushed] == kmap.ids()
    times = [r.timestamp_ns for r in flushed]
    assert times == sorted(times) and tracker.flush() == ()


def test_an_implausible_scale_change_is_not_applied_and_the_keyframes_are_mapped():
    frames, ds = small_sequence()
    tracker, results, kmap = _run(dataclasses.replace(SHORT, refine_max_scale_change=1.01), frames, ds.rig)
    assert tracker.counts.get("refinement_rejected") == 1 and "refinements" not in tracker.counts
    assert len(kmap) > 0 and [kf.keyframe_id for r in results for kf in r.keyframes()] == kmap.ids()


def test_inlier_views_keeps_views_near_the_projection_and_in_front():
    """A view within max_px of its point's projection is kept; one far off, or of a point
    behind the camera, is dropped; a track left with one view goes."""
    from smapkit_plugins.trackers.gtsam_vio.history import _inlier_views

    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    cams = {0: np.eye(4), 1: np.eye(4)}
    cams[1][0, 3] = -0.5                                   # camera 1 at x = +0.5: cam_T_world shifts x by -0.5
    points = {7: np.array([0.2, 0.1, 2.0]), 8: np.array([0.0, 0.0, -1.0])}
    uv0 = K[:2, :2] @ (points[7][:2] / 2.0) + K[:2, 2]       # exact in camera 0
    uv1 = K[:2, :2] @ (np.array([-0.3, 0.1]) / 2.0) + K[:2, 2]
    views = {7: {0: uv0, 1: uv1 + [2.0, 0.0]}, 8: {0: np.array([50.0, 40.0]), 1: np.array([50.0, 40.0])}}
    kept = _inlier_views(views, points, cams, K, max_px=3.0, min_depth=0.1)
    assert list(kept) == [7] and set(kept[7]) == {0, 1}
    views[7][1] = uv1 + [5.0, 0.0]                          # beyond 3 px: track 7 keeps one view and goes
    assert _inlier_views(views, points, cams, K, max_px=3.0, min_depth=0.1) == {}


def test_a_later_batch_may_change_the_scale_less_than_the_first():
    from smapkit_plugins.trackers.gtsam_vio.refine import scale_change_allowed

    cfg = GtsamVioConfig()
    assert cfg.refine_max_later_scale_change < cfg.refine_max_scale_change
    assert scale_change_allowed(1.3, cfg, applied_before=False)     # the first batch fixes the start's scale
    assert not scale_change_allowed(1.3, cfg, applied_before=True)  # a later one only refines it
    assert not scale_change_allowed(1 / 1.3, cfg, applied_before=True)
    assert scale_change_allowed(1.05, cfg, applied_before=True)
    assert not scale_change_allowed(1.6, cfg, applied_before=False)


def _shifted(x: float, y: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, 0.0)
    return T


def test_frames_between_keyframes_move_with_the_state_they_were_posed_from():
    """A frame is predicted from its keyframe's state of that moment, and the sliding window
    moves the keyframe afterwards. A batch that keeps the keyframe where the window moved it
    must still move the frame as far as the keyframe moved since the frame was posed, blended
    towards the next keyframe's correction (its batch state against its prediction)."""
    from collections import deque

    from smapkit.core.interfaces import KeyframeMap

    frames, ds = small_sequence()
    tracker = GtsamVioTracker(SHORT)
    tracker.start(ds.rig, KeyframeMap())
    tracker._history_reset()
    empty = (np.zeros(0, np.int64), np.zeros((0, 2)))
    kfs = [KeyframeTracks(0, 1_000, *empty), KeyframeTracks(1, 3_000, *empty)]
    tracker.history = list(kfs)
    cam = tracker.imu_T_cam
    posed_a, predicted_b = _shifted(0, 0), _shifted(0.2, 0)
    tracker.posed = deque([(10, 1_000, 1_000, posed_a @ cam), (11, 2_000, 2_000, _shifted(0.1, 0) @ cam),
                           (12, 2_500, 2_500, _shifted(0.15, 0) @ cam)], maxlen=100)
    tracker.posed_ref = {10: (0, posed_a), 11: (0, posed_a)}   # frame 12: posed otherwise (no reference)
    tracker.kf_predicted = {1: (0, predicted_b)}
    latest = {0: _shifted(0, 0.05), 1: _shifted(0.2, 0.05)}    # where the window moved them
    new = {0: State(_shifted(0, 0.05), np.zeros(3), None), 1: State(_shifted(0.2, 0.08), np.zeros(3), None)}
    out = {r.frame_index: r.world_T_cam for r in tracker._recover_history(kfs, latest, new, frames[-1], {})}
    # frame 10 moved with its keyframe since it was posed (the latest state says: not at all)
    np.testing.assert_allclose(out[10][:3, 3], (_shifted(0, 0.05) @ cam)[:3, 3], atol=1e-9)
    # halfway to keyframe 1: half of each correction, 5 cm and 8 cm
    np.testing.assert_allclose(out[11][:3, 3], (_shifted(0.1, 0.065) @ cam)[:3, 3], atol=1e-9)
    # without a reference: the correction between the latest states (0 and 3 cm), 3/4 of the way
    np.testing.assert_allclose(out[12][:3, 3], (_shifted(0.15, 0.0225) @ cam)[:3, 3], atol=1e-9)
    # the batch states are the reference of a later batch
    assert tracker.posed_ref[11][0] == 0 and np.allclose(tracker.posed_ref[11][1], new[0].world_T_body)
    assert np.allclose(tracker.kf_predicted[1][1], new[1].world_T_body)


def test_the_start_frame_is_remembered_as_posed_from_the_start_s_newest_keyframe():
    """So that a refinement moves it as that keyframe moved since (the window moves it after)."""
    from smapkit.core.interfaces import KeyframeMap

    frames, ds = small_sequence()
    tracker = GtsamVioTracker(SHORT)
    tracker.start(ds.rig, KeyframeMap())
    start = next(r for r in (tracker.track(f) for f in frames) if r.ok)
    kf_id, world_T_body = tracker.posed_ref[start.frame_index]
    assert kf_id == tracker.last_kf.kf_id
    np.testing.assert_allclose(world_T_body @ tracker.imu_T_cam, start.world_T_cam, atol=1e-9)


def _triangulate_tracks_one_by_one(kfs, cam_poses, K, *, min_views=3, min_ray_deg=1.2, max_px=3.0, min_depth=0.1,
                                   max_depth=40.0):
    """The reference: each track on its own, as the batch solved them before they were batched."""
    from smapkit_plugins.trackers.gtsam_vio.history import _views
    from smapkit_plugins.trackers.gtsam_vio.init import triangulate

    K_inv = np.linalg.inv(K)
    c_T_w = {k: np.linalg.inv(T) for k, T in cam_poses.items()}
    cos_min = np.cos(np.radians(min_ray_deg))
    points, kept = {}, {}
    for tid, views in _views(kfs).items():
        ks = [k for k in views if k in c_T_w]
        if len(ks) < min_views:
            continue
        xs = {k: K_inv[:2, :2] @ views[k] + K_inv[:2, 2] for k in ks}
        rays = np.asarray([c_T_w[k][:3, :3].T @ np.array([*xs[k], 1.0]) for k in ks])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        if float(np.min(rays @ rays.T)) > cos_min:
            continue
        Xw = triangulate([c_T_w[k] for k in ks], [xs[k] for k in ks])
        if not np.isfinite(Xw).all():
            continue
        good = {}
        for k in ks:
            p = c_T_w[k][:3, :3] @ Xw + c_T_w[k][:3, 3]
            if min_depth <= p[2] <= max_depth and \
                    np.linalg.norm(K[:2, :2] @ (p[:2] / p[2]) + K[:2, 2] - views[k]) <= max_px:
                good[k] = views[k]
        if len(good) >= max(2, min_views):
            points[tid], kept[tid] = Xw, good
    return points, kept


def test_tracks_triangulated_together_are_the_tracks_triangulated_one_by_one():
    from smapkit.core.geometry import so3_exp
    from smapkit_plugins.trackers.gtsam_vio.history import triangulate_tracks

    rng = np.random.default_rng(7)
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    poses = {}
    for k in range(8):                      # a camera moving sideways, looking along +z
        T = np.eye(4)
        T[:3, :3] = so3_exp(rng.normal(scale=0.03, size=3))
        T[:3, 3] = [0.15 * k, 0.02 * rng.normal(), 0.0]
        poses[k] = T
    n_tracks = 400
    world = np.column_stack([rng.uniform(-2, 3, n_tracks), rng.uniform(-1.5, 1.5, n_tracks),
                             rng.uniform(1.0, 6.0, n_tracks)])
    world[:20, 2] = -1.0                    # behind every camera
    world[20:40, 2] = 300.0                 # too far for any parallax
    world[40:100, 2] = 25.0                 # in range, seen with too little parallax by a few views
    ids, uvs = {k: [] for k in poses}, {k: [] for k in poses}
    for tid, X in enumerate(world):
        first = int(rng.integers(0, 5))
        for k in range(first, min(8, first + int(rng.integers(2, 7)))):   # 2 to 6 views, some too few
            c_T_w = np.linalg.inv(poses[k])
            p = c_T_w[:3, :3] @ X + c_T_w[:3, 3]
            uv = (K @ p)[:2] / p[2] + rng.normal(scale=0.5, size=2)
            if rng.random() < 0.05:
                uv += rng.normal(scale=20.0, size=2)                       # an outlier view
            ids[k].append(tid)
            uvs[k].append(uv)
    kfs = [KeyframeTracks(k, k * 10**8, np.array(ids[k], np.int64), np.array(uvs[k], np.float64)) for k in poses]
    cams = {k: poses[k] for k in list(poses)[:-1]}          # one keyframe not posed: its views do not count
    for settings in ({}, {"min_views": 2, "min_ray_deg": 0.5, "max_px": 1.5}):
        points, kept = triangulate_tracks(kfs, cams, K, **settings)
        ref_points, ref_kept = _triangulate_tracks_one_by_one(kfs, cams, K, **settings)
        assert list(points) == list(ref_points) and len(points) > 100     # the same tracks, in the same order
        for tid in ref_points:
            np.testing.assert_allclose(points[tid], ref_points[tid], rtol=1e-9, atol=1e-12)
            assert list(kept[tid]) == list(ref_kept[tid])
        assert len(points) < n_tracks - 40                                   # the filters removed tracks
