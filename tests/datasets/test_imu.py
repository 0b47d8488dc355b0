"""IMU streams: slicing between frames."""
import numpy as np
import pytest

from smapkit.datasets.imu import ImuStream


def test_imu_between_is_half_open():
    ts = np.arange(0, 100, 10, dtype=np.int64)
    imu = ImuStream(ts, np.zeros((10, 3)), np.ones((10, 3)))
    got = [s.timestamp_ns for s in imu.between(20, 50)]
    assert got == [30, 40, 50]
    assert imu.rate_hz == pytest.approx(1e8)
