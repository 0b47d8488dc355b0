"""gtsam_vio / gtsam_vo on short rendered sequences: the shared suite and bad input."""
import dataclasses

import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import KeyframeMap
from smapkit.testing import TrackerSuite, small_sequence
from smapkit.core.types import ImuSample, per_frame
from smapkit_plugins.trackers.gtsam_vio.config import GtsamVoConfig
from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioConfig, GtsamVioTracker


SHORT_INIT = GtsamVioConfig(init_kf_parallax_deg=1.0, init_min_span_s=1.0, init_keyframes=10, refine_after_s=[])
"""The suite's 3 s leave no time for the history refinement (test_history.py runs the suite with it)."""


class TestGtsamVio(TrackerSuite):
    """The suite's sequence (160x120, 3 s) is shorter than the default moving initialisation's
    4 s window, so the suite runs with a 1 s window of 10 keyframes at 1.0 deg parallax."""

    plugin = "gtsam_vio"

    @pytest.fixture
    def instance(self):
        return GtsamVioTracker(SHORT_INIT)


class TestGtsamVo(TrackerSuite):
    plugin = "gtsam_vo"


class TestGtsamVioRecoveringItsStart(TrackerSuite):
    """The suite with ``recover_start``: results carry the start window's frames."""

    plugin = "gtsam_vio"

    @pytest.fixture
    def instance(self):
        return GtsamVioTracker(dataclasses.replace(SHORT_INIT, recover_start=True))


def test_a_recovered_start_poses_the_window_frames_and_maps_its_keyframes_first():
    from smapkit.evaluation.trajectory import ate

    frames, _ = small_sequence()
    tracker = GtsamVioTracker(dataclasses.replace(SHORT_INIT, recover_start=True, visual_start=False))
    results, kmap = _run(tracker, frames)
    start = next(r for r in results if r.ok)
    assert start.recovered and not any(r.recovered for r in results if r is not start)
    back = [r.frame_index for r in start.recovered]
    assert back == sorted(back) and back[-1] < start.frame_index and all(r.ok for r in start.recovered)
    # the window's keyframes went into the map before the start frame's, in time order
    made = [kf.keyframe_id for r in results for kf in r.keyframes()]
    assert kmap.ids() == made and len([r for r in start.recovered if r.keyframe is not None]) >= 1
    times = [kmap.get(i).timestamp_ns for i in kmap.ids()]
    assert times == sorted(times)
    # the recovered frames have the window's shape: Sim3 ATE against the ground truth of a few mm
    ts = np.array([r.timestamp_ns for r in start.recovered], np.int64)
    est = np.stack([r.world_T_cam for r in start.recovered])
    gt = np.stack([frames[r.frame_index].gt_world_T_cam for r in start.recovered])
    assert ate(ts, est, ts, gt, align="sim3")["ate_rmse_m"] < 0.01
    final = per_frame(results)
    assert [r.frame_index for r in final] == [f.index for f in frames]
    assert sum(r.ok for r in final) == sum(r.ok for r in results) + len(start.recovered)
    assert tracker.stats()["frames_not_ok"] == sum(not r.ok for r in final)
    assert tracker.stats()["recovered_frames"] == len(start.recovered)


def _run(tracker, frames, rig=None):
    _, ds = small_sequence()
    kmap = KeyframeMap()
    tracker.start(rig or ds.rig, kmap)
    results = [tracker.track(f) for f in frames]
    tracker.finish()
    return results, kmap


def _assert_rigid(results):
    poses = np.stack([r.world_T_cam for r in results])
    assert np.isfinite(poses).all()
    R = poses[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-6)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-6)


def test_dataset_without_imu_is_one_line_suggesting_gtsam_vo_or_ground_truth():
    _, ds = small_sequence()
    rig = dataclasses.replace(ds.rig, imu_noise=None)
    with pytest.raises(SmapkitError, match="gtsam_vo") as err:
        GtsamVioTracker(GtsamVioConfig()).start(rig, KeyframeMap())
    assert "tracker=groundtruth" in str(err.value) and "\n" not in str(err.value)


def test_non_positive_focal_length_keeps_the_run_alive():
    frames, ds = small_sequence()
    rig = dataclasses.replace(ds.rig, camera=dataclasses.replace(ds.rig.camera, fx=-1.0))
    tracker = GtsamVioTracker(GtsamVioConfig())
    results, kmap = _run(tracker, frames[:10], rig)
    assert len(results) == 10 and not any(r.ok for r in results) and len(kmap) == 0
    assert tracker.stats()["bad_calibration"] == 1
    _assert_rigid(results)


def test_nan_imu_dropped_burst_textureless_frames_and_a_gap_are_survived():
    frames, _ = small_sequence()
    frames = list(frames)
    bad = []
    for f in frames:
        imu = list(f.imu)
        if 30 <= f.index < 33:                      # NaN samples
            imu = [ImuSample(s.timestamp_ns, np.full(3, np.nan), s.accel) for s in imu]
        if 40 <= f.index < 42:                      # a dropped IMU burst
            imu = []
        image = f.image
        if 45 <= f.index < 48:                      # frames without texture
            image = np.full_like(f.image, 128)
        bad.append(dataclasses.replace(f, imu=tuple(imu), image=image))
    # a timestamp gap of 2 s before the last 5 frames
    gap = int(2e9)
    bad = bad[:55] + [dataclasses.replace(f, timestamp_ns=f.timestamp_ns + gap) for f in bad[55:]]
    tracker = GtsamVioTracker(SHORT_INIT)
    results, _ = _run(tracker, bad)
    assert len(results) == len(bad)
    _assert_rigid(results)
    stats = tracker.stats()
    assert stats["bad_imu_samples"] >= 20 and stats["imu_gaps"] >= 1 and stats["timestamp_gaps"] == 1
    assert stats["frames_not_ok"] == sum(not r.ok for r in per_frame(results))   # as the run's files count


def test_a_creeping_camera_is_not_at_rest_a_vibrating_one_is():
    """Under ``static_flow_px`` a frame both, but only the vibrating image stays put over the
    static window; a creeping camera given a zero-motion factor would lose every landmark."""
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    ids = np.arange(60)
    base = rng.uniform(0, 700, (60, 2))
    dt = int(0.05e9)

    def still_for_s(motion_px_per_frame: float, jitter_px: float) -> float:
        tracker = GtsamVioTracker(GtsamVioConfig())
        tracker.still_since, tracker.still_tracks = None, []
        prev_uv = base
        for k in range(1, 30):
            uv = base + [motion_px_per_frame * k, 0.0] + rng.normal(0, jitter_px, base.shape)
            flow = float(np.median(np.linalg.norm(uv - prev_uv, axis=1)))
            tracks = SimpleNamespace(ids=ids, uv=uv, flow_px=flow, tracked=len(ids))
            tracker._update_still(tracks, k * dt, (k - 1) * dt)
            prev_uv = uv
        return (29 * dt - tracker.still_since) * 1e-9

    cfg = GtsamVioConfig()
    assert still_for_s(0.0, 0.3) >= cfg.static_window_s     # vibration: at rest once the window is full
    assert still_for_s(0.8, 0.05) < cfg.static_window_s     # 0.8 px a frame: never a full window


def test_structure_from_motion_windows_shrink_from_the_whole_window():
    from smapkit_plugins.trackers.gtsam_vio.start import fallback_window_sizes

    assert fallback_window_sizes(15, 10, 4) == [15, 10, 5]   # gtsam_vio's window
    assert fallback_window_sizes(10, 10, 4) == [10, 5]       # gtsam_vo's
    assert fallback_window_sizes(10, 10, 6) == [10]
    assert fallback_window_sizes(4, 10, 4) == [4]


def test_a_tracker_that_never_starts_says_so_at_the_end(caplog):
    frames, _ = small_sequence()
    still = [dataclasses.replace(f, image=frames[0].image) for f in frames[:30]]   # no parallax, ever
    tracker = GtsamVioTracker(GtsamVoConfig())
    with caplog.at_level("WARNING"):
        results, kmap = _run(tracker, still)
    assert not any(r.ok for r in results) and len(kmap) == 0
    assert "never initialised in 30 frames" in caplog.text


def test_keyframes_posed_without_landmarks_stay_out_of_the_map():
    frames, _ = small_sequence()
    dark = [dataclasses.replace(f, image=np.zeros_like(f.image)) if f.index >= 45 else f for f in frames]
    tracker = GtsamVioTracker(SHORT_INIT)
    results, kmap = _run(tracker, dark)
    first = next(r.frame_index for r in results if r.ok)
    assert first < 40, "the suite's window should start it before the dark frames"
    assert not any(r.ok for r in results[45:])
    assert any(r.keyframe is not None for r in results[:45])
    assert all(r.keyframe is None for r in results[45:])          # IMU-only keyframes are not mapped
    assert max(kmap.get(i).frame_index for i in kmap.ids()) < 45


def _failing_once(tracker, after_updates: int):
    """Make the tracker's backend raise GTSAM's (multi-line, blank-first-line) error once, at its
    ``after_updates``-th update after the start."""
    backend, calls = tracker.backend, {"n": 0}
    update = backend.update

    def flaky(*args, **kwargs):
        if tracker.initialised:
            calls["n"] += 1
            if calls["n"] == after_updates:
                raise RuntimeError("\nIndeterminate linear system detected while working near variable\n"
                                   "7782220156096218824 (Symbol: l1736).\n")
        return update(*args, **kwargs)

    backend.update = flaky


@pytest.mark.parametrize("warm", [True, False])
def test_a_backend_failure_while_tracking_restarts_warm_and_keeps_the_trajectory(warm, caplog):
    """A GTSAM failure mid-run: with ``warm_restart`` the next window starts at that frame from
    the carried state (no frame lost, the trajectory continuous); without, the tracker
    re-initialises and frames are lost. The warning names the error's first non-empty line."""
    from smapkit.core.types import per_frame
    from smapkit.evaluation.trajectory import ate

    frames, _ = small_sequence()
    tracker = GtsamVioTracker(dataclasses.replace(SHORT_INIT, warm_restart=warm))
    _, ds = small_sequence()
    tracker.start(ds.rig, KeyframeMap())
    _failing_once(tracker, 6)
    with caplog.at_level("WARNING"):
        results = [tracker.track(f) for f in frames]
    tracker.finish()
    stats = tracker.stats()
    assert stats["backend_failures"] == 1
    assert "RuntimeError: Indeterminate linear system detected" in caplog.text
    final = per_frame(results)
    ok = np.array([r.ok for r in final])
    first = int(np.argmax(ok))
    if not warm:
        assert stats["reinitialisations"] == 1 and stats["warm_restarts"] == 0 and not ok[first:].all()
        return
    assert stats["warm_restarts"] == 1 and stats["reinitialisations"] == 0
    assert ok[first:].all(), f"{int((~ok[first:]).sum())} frames lost after the start"
    ts = np.array([r.timestamp_ns for r in final])[first:]
    est = np.stack([r.world_T_cam for r in final])[first:]
    gt = np.stack([f.gt_world_T_cam for f in frames])[first:]
    assert ate(ts, est, ts, gt, align="se3")["ate_rmse_m"] < 0.05


def test_an_unknown_backend_factorization_is_one_line():
    from smapkit_plugins.trackers.gtsam_vio.backend import Backend, BackendConfig

    _, ds = small_sequence()
    with pytest.raises(SmapkitError, match="factorization='lu'; choose cholesky or qr"):
        Backend(BackendConfig(factorization="lu"), ds.rig.camera, ds.rig.imu_T_cam)
    assert Backend(BackendConfig(factorization="qr"), ds.rig.camera, ds.rig.imu_T_cam).smoother is not None


@pytest.mark.parametrize("after_solve", [True, False])
def test_a_keyframe_is_solved_once_when_its_landmarks_come_from_the_prediction(after_solve):
    """``triangulate_after_solve=False``: a tracked keyframe's new landmarks are triangulated at
    its IMU-predicted pose and the window is solved once (True: solved, triangulated, solved
    again); both track the suite's sequence within 5 cm."""
    from smapkit.core.types import per_frame
    from smapkit.evaluation.trajectory import ate

    frames, ds = small_sequence()
    tracker = GtsamVioTracker(dataclasses.replace(SHORT_INIT, triangulate_after_solve=after_solve))
    tracker.start(ds.rig, KeyframeMap())
    solves = {"n": 0}
    update = tracker.backend.update

    def counted(*args, **kwargs):
        solves["n"] += 1
        return update(*args, **kwargs)

    tracker.backend.update = counted
    results = [tracker.track(f) for f in frames]
    tracker.finish()
    stats = tracker.stats()
    tracked_kfs = stats["keyframes"] - 1     # the start's keyframe came from the window solve
    assert stats["initialisations"] == 1 and tracked_kfs > 5
    window_solves = solves["n"] - 1          # the start solves its window once with update()
    if after_solve:
        assert window_solves > tracked_kfs
    else:
        assert window_solves == tracked_kfs
    final = [r for r in per_frame(results) if r.ok]
    ts = np.array([r.timestamp_ns for r in final])
    est = np.stack([r.world_T_cam for r in final])
    gt = np.stack([frames[r.frame_index].gt_world_T_cam for r in final])
    assert ate(ts, est, ts, gt, align="se3")["ate_rmse_m"] < 0.05
