"""Checks on real sensor data in ../shared/data (skipped when the folder is absent)."""
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from smapkit.datasets.base import SkipCounter
from smapkit.datasets.euroc import read_euroc_imu
from smapkit.core.interfaces import KeyframeMap
from smapkit.core.types import ImuNoise

DATA = Path(__file__).resolve().parents[4].parent / "shared" / "data"
V102 = DATA / "euroc_v102_imu_gt" / "mav0"
V101 = DATA / "euroc_v101_micro"


@pytest.mark.skipif(not V102.is_dir(), reason="../shared/data/euroc_v102_imu_gt is absent")
def test_preintegration_predicts_the_next_state_of_real_euroc_imu():
    """1 s windows from the ground-truth state and biases: the plugin's own set-up."""
    import gtsam

    from smapkit_plugins.trackers.gtsam_vio.imu import ImuBuffer, bias, preintegration_params

    stream = read_euroc_imu(V102 / "imu0" / "data.csv", SkipCounter("test"))
    buf = ImuBuffer(200.0)
    buf.add(zip(stream.timestamps_ns, stream.gyro, stream.accel))
    rows = [ln.split(",") for ln in (V102 / "gt0" / "data.csv").read_text().splitlines() if ln and ln[0] != "#"]
    t = np.array([int(r[0]) for r in rows], np.int64)
    gt = np.array([[float(x) for x in r[1:]] for r in rows])
    params = preintegration_params(ImuNoise(), np.array([0.0, 0.0, -9.81]))   # EuRoC's ADIS16448 densities
    errors = []
    for i in range(0, len(t) - 40, 40):                     # 40 Hz ground truth: 1 s windows
        j = i + 40
        if t[j] > buf.t[-1]:
            break
        R0 = Rotation.from_quat(gt[i, [4, 5, 6, 3]]).as_matrix()
        R1 = Rotation.from_quat(gt[j, [4, 5, 6, 3]]).as_matrix()
        b = bias(gt[i, 10:13], gt[i, 13:16])
        pim = gtsam.PreintegratedCombinedMeasurements(params, b)
        buf.integrate(pim, t[i], t[j])
        pred = pim.predict(gtsam.NavState(gtsam.Rot3(R0), gt[i, 0:3], gt[i, 7:10]), b)
        dp = np.linalg.norm(np.asarray(pred.position()) - gt[j, 0:3])
        dr = np.degrees(Rotation.from_matrix(pred.attitude().matrix().T @ R1).magnitude())
        errors.append((dp, dr))
    errors = np.asarray(errors)
    assert len(errors) >= 30
    med = np.median(errors, axis=0)
    assert med[0] < 0.04, f"median position error {med[0]:.3f} m"
    assert med[1] < 0.3, f"median rotation error {med[1]:.3f} deg"


@pytest.mark.skipif(not V101.is_dir(), reason="../shared/data/euroc_v101_micro is absent")
def test_static_start_of_real_v101():
    """The 95 static frames: static initialisation, gyro bias, no drift."""
    from smapkit.datasets.euroc import EurocConfig, EurocDataset
    from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioConfig, GtsamVioTracker

    ds = EurocDataset(EurocConfig(path=str(V101), groundtruth_file="V101_cam0_groundtruth.txt"))
    tracker = GtsamVioTracker(GtsamVioConfig())
    tracker.start(ds.rig, KeyframeMap())
    results = [tracker.track(f) for f in ds]
    tracker.finish()
    stats = tracker.stats()
    assert stats["static_initialisations"] == 1 and stats["reinitialisations"] == 0
    assert 0 <= stats["initialised_at_frame"] < 40
    bg = tracker._static_bg
    assert np.abs(bg - np.array([-0.0022, 0.0207, 0.0764])).max() < 0.005, bg
    ok = np.stack([r.world_T_cam[:3, 3] for r in results if r.ok])
    assert len(ok) >= 60
    assert np.linalg.norm(ok - ok[0], axis=1).max() < 0.02
    # gravity. The file's quaternion is that of cam0_R_world, the inverse of its header's
    # T_W_cam0 rotation: its transpose times T_BS^T matches EuRoC's body ground truth at the
    # start (state_groundtruth_estimate0, q_wxyz 0.0605 -0.8285 -0.0590 -0.5536) to 0.02 deg.
    # A static start cannot tell tilt from accelerometer bias, and V1_01's ground-truth bias is
    # large, (-0.0125, 0.5477, 0.0691) m/s^2 (same row): the accelerometer's direction is 2.7 deg
    # from gravity. So the estimate is checked against the specific force the ground truth
    # predicts with that bias (1 deg), and against gravity alone (3 deg; a wrong sign, unit or
    # frame gives tens of degrees).
    first = next(f for f in ds if f.gt_world_T_cam is not None)
    world_R_body = first.gt_world_T_cam[:3, :3].T @ ds.rig.imu_T_cam[:3, :3].T
    up_body = world_R_body.T @ np.array([0.0, 0.0, 9.81])
    accel_bias_gt = np.array([-0.0125, 0.5477, 0.0691])
    g_est = tracker.gravity_body_at_init / np.linalg.norm(tracker.gravity_body_at_init)

    def angle(a, b):
        return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0)))

    assert angle(-g_est, up_body + accel_bias_gt) < 1.0
    assert angle(-g_est, up_body) < 3.0
