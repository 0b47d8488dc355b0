"""The camera-IMU time-offset calibration step (on the real handheld rig; the rendered suite
sequence turns too slowly for it: its cost curve is flat within 0.02 deg over +-30 ms)."""
from pathlib import Path

import numpy as np
import pytest

from smapkit_plugins.trackers.gtsam_vio.imu import ImuBuffer
from smapkit_plugins.trackers.gtsam_vio.time_offset import estimate_time_offset

HANDHELD = Path(__file__).resolve().parents[4].parent / "shared" / "data" / "handheld_vi_room"


def _buffer(stream) -> ImuBuffer:
    buf = ImuBuffer(200.0, keep_s=1e6)
    buf.add(zip(stream.timestamps_ns, stream.gyro, stream.accel))
    return buf


@pytest.mark.skipif(not HANDHELD.is_dir(), reason="../shared/data/handheld_vi_room is absent")
def test_handheld_rig_has_a_camera_lag():
    from smapkit.datasets.euroc import EurocConfig, EurocDataset

    ds = EurocDataset(EurocConfig(path=str(HANDHELD), max_frames=150))
    cam = ds.rig.camera
    buf = _buffer(ds.imu)
    td, err_deg, pairs = estimate_time_offset(ds, cam.K, cam.width, cam.height, buf, ds.rig.imu_T_cam[:3, :3],
                                              max_offset_s=0.1, step_s=0.002)
    # the image motion follows the gyro by tens of milliseconds (measured: about -49 ms on 400 frames)
    assert -0.08 < td < -0.02, td
    from smapkit_plugins.trackers.gtsam_vio.time_offset import offset_cost, visual_rotations
    assert err_deg < np.degrees(offset_cost(visual_rotations(ds, cam.K, cam.width, cam.height), buf,
                                            ds.rig.imu_T_cam[:3, :3], 0.0))
