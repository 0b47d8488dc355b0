"""IMU samples of a dataset (:class:`ImuStream`) and reading them from a table."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from smapkit.core.types import ImuSample
from smapkit.datasets.base import SkipCounter
from smapkit.datasets.tables import Table, finite_rows, increasing


@dataclass(frozen=True)
class ImuStream:
    """All IMU samples of a dataset: ``timestamps_ns`` (N,) int64, ``gyro`` and ``accel`` (N, 3)."""

    timestamps_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray

    def __len__(self) -> int:
        return int(self.timestamps_ns.shape[0])

    @property
    def rate_hz(self) -> float:
        """Median sample rate."""
        if len(self) < 2:
            return 0.0
        return float(1e9 / np.median(np.diff(self.timestamps_ns)))

    def between(self, after_ns: int, until_ns: int) -> tuple[ImuSample, ...]:
        """Samples with ``after_ns < t <= until_ns``."""
        i0 = int(np.searchsorted(self.timestamps_ns, after_ns, side="right"))
        i1 = int(np.searchsorted(self.timestamps_ns, until_ns, side="right"))
        return tuple(ImuSample(int(self.timestamps_ns[i]), self.gyro[i].copy(), self.accel[i].copy())
                     for i in range(i0, i1))


def imu_from_table(table: Table, time_unit: str, gyro_cols: Sequence[int], accel_cols: Sequence[int],
                   skips: SkipCounter) -> ImuStream:
    """An :class:`ImuStream` from table columns, with NaN/inf rows and repeats dropped."""
    times = table.times_ns(0, time_unit)
    values = table.floats(list(gyro_cols) + list(accel_cols))
    keep = finite_rows(values, table, skips)
    table, times, values = table.subset(keep), times[keep], values[keep]
    keep = increasing(times, table, skips)
    times, values = times[keep], values[keep]
    return ImuStream(times, values[:, :3].copy(), values[:, 3:6].copy())
