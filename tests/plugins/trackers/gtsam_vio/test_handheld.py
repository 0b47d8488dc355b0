"""gtsam_vio on the real handheld visual-inertial recording (no ground truth; skipped when
../shared/data/handheld_vi_room is absent): tracking without loss, plausible biases and speed,
and plane-sweep depth from its poses that agrees between neighbouring keyframes."""
from pathlib import Path

import numpy as np
import pytest

from smapkit.core.interfaces import KeyframeMap
from smapkit.testing import build

HANDHELD = Path(__file__).resolve().parents[4].parent / "shared" / "data" / "handheld_vi_room"
pytestmark = pytest.mark.skipif(not HANDHELD.is_dir(), reason="../shared/data/handheld_vi_room is absent")


@pytest.fixture(scope="module")
def tracked():
    """The whole recording tracked with the time offset the calibration step estimates."""
    from smapkit.datasets.euroc import EurocConfig, EurocDataset
    from smapkit_plugins.trackers.gtsam_vio.imu import ImuBuffer
    from smapkit_plugins.trackers.gtsam_vio.time_offset import estimate_time_offset
    from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioConfig, GtsamVioTracker

    head = EurocDataset(EurocConfig(path=str(HANDHELD), max_frames=150))
    cam = head.rig.camera
    buf = ImuBuffer(200.0, keep_s=1e6)
    buf.add(zip(head.imu.timestamps_ns, head.imu.gyro, head.imu.accel))
    offset, _, _ = estimate_time_offset(head, cam.K, cam.width, cam.height, buf, head.rig.imu_T_cam[:3, :3],
                                        max_offset_s=0.1, step_s=0.002)
    ds = EurocDataset(EurocConfig(path=str(HANDHELD)))
    tracker = GtsamVioTracker(GtsamVioConfig(time_offset_s=offset))
    kmap = KeyframeMap()
    tracker.start(ds.rig, kmap)
    results = [tracker.track(f) for f in ds]
    tracker.finish()
    return tracker, kmap, results


def test_tracking_starts_within_3_s_and_no_frame_after_is_lost(tracked):
    """Live: the visual start poses from about 2 s on, the visual-inertial start follows."""
    tracker, _, results = tracked
    ok = np.array([r.ok for r in results])
    first = int(np.argmax(ok))
    assert ok.any() and (results[first].timestamp_ns - results[0].timestamp_ns) * 1e-9 <= 3.0
    assert ok[first:].all(), f"{int((~ok[first:]).sum())} frames not ok after the start at {first}"
    assert tracker.stats()["visual_start_at_frame"] == first


def test_every_frame_after_initialisation_is_tracked_with_plausible_state(tracked):
    from smapkit.core.types import per_frame

    tracker, _, results = tracked
    stats = tracker.stats()
    final = per_frame(results)          # the visual start's poses moved into the metric frame or taken back
    ok = np.array([r.ok for r in final])
    assert ok.any() and stats["reinitialisations"] == 0
    first = int(np.argmax(ok))
    assert first <= stats["initialised_at_frame"]
    assert ok[first:].all(), f"{int((~ok[first:]).sum())} frames not ok after initialisation at {first}"
    assert np.linalg.norm(stats["gyro_bias"]) < 0.05 and np.linalg.norm(stats["accel_bias"]) < 1.0
    poses = np.stack([r.world_T_cam for r in final[first:]])
    t = np.array([r.timestamp_ns for r in final[first:]]) * 1e-9
    speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / np.diff(t)
    assert speed.max() < 2.0
    assert np.linalg.norm(poses[-1, :3, 3] - poses[0, :3, 3]) > 0.2   # it did move: the checks mean something


def _disagreement(ref, ref_depth, other, other_depth) -> float:
    """Median |z - z_other| / z_other of the reference depth reprojected into ``other``."""
    cam = ref.camera
    v, u = np.nonzero(ref_depth > 0)
    z = ref_depth[v, u]
    pts = np.linalg.inv(cam.K) @ np.stack([u * z, v * z, z])
    world = ref.world_T_cam[:3, :3] @ pts + ref.world_T_cam[:3, 3:4]
    T = np.linalg.inv(other.world_T_cam)
    p = T[:3, :3] @ world + T[:3, 3:4]
    uv = cam.K @ p
    uu, vv = np.round(uv[0] / uv[2]).astype(int), np.round(uv[1] / uv[2]).astype(int)
    inside = (p[2] > 0) & (uu >= 0) & (uu < cam.width) & (vv >= 0) & (vv < cam.height)
    seen = other_depth[vv[inside], uu[inside]]
    valid = seen > 0
    assert valid.sum() > 1000
    return float(np.median(np.abs(p[2][inside][valid] - seen[valid]) / seen[valid]))


def test_plane_sweep_depth_from_its_poses_is_multi_view_consistent(tracked):
    _, kmap, _ = tracked
    selector, mvs = build("keyframes", "penalty"), build("mvs", "planesweep")
    ids = kmap.ids()
    assert len(ids) >= 8
    medians = []
    for kid in ids[len(ids) // 4::max(1, len(ids) // 6)][:4]:
        window = selector.select(kmap, kid)
        neighbour = window.sources[0]
        other = selector.select(kmap, neighbour.keyframe_id)
        medians.append(_disagreement(window.reference, mvs.predict(window).depth, neighbour,
                                     mvs.predict(other).depth))
    assert np.median(medians) < 0.05, medians
