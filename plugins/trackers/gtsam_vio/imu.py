"""IMU handling of the GTSAM trackers: a validated sample buffer and the preintegration set-up.

Conventions (the same as :mod:`smapkit.world.imu` and EuRoC):

- Samples are in the body (IMU) frame: ``gyro`` rad/s, ``accel`` m/s^2 (specific force, so a
  body at rest reads ``-R^T g``).
- Sample ``k`` at ``t_k`` stands for the interval ``[t_k, t_{k+1})`` (piecewise constant,
  GTSAM's ``integrateMeasurement(acc_k, gyro_k, t_{k+1} - t_k)``). An interval ``[t_a, t_b)``
  that starts between samples uses the sample before ``t_a`` for its first piece.
- The world frame of the preintegration is the rig's ``gravity_world`` frame (gravity
  ``(0, 0, -|g|)`` for smapkit's datasets); nothing here assumes a dataset.

Continuous-time densities (``ImuNoise``) go to GTSAM as covariances ``density^2`` (GTSAM
divides by ``dt`` itself), the bias random walks as the combined factor's bias covariances.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from smapkit.core.types import ImuNoise, ImuSample

log = logging.getLogger(__name__)

MAX_GYRO = 35.0      # rad/s (2000 deg/s: beyond any MEMS range)
MAX_ACCEL = 160.0    # m/s^2 (16 g)


def preintegration_params(noise: ImuNoise, gravity_world: np.ndarray, noise_scale: float = 1.0,
                          bias_walk_scale: float = 1.0, integration_sigma: float = 1e-4):
    """``gtsam.PreintegrationCombinedParams`` of a rig.

    Args:
        noise: continuous-time densities (``SensorRig.imu_noise``).
        gravity_world: (3,) gravity in the world frame of the estimates, m/s^2.
        noise_scale: multiplies the white-noise densities (real IMUs are often noisier than
            their data sheet; 1 keeps the calibration's values).
        bias_walk_scale: multiplies the bias random-walk densities.
        integration_sigma: position integration noise (m/s^2/sqrt(Hz)) for the discretisation.
    """
    import gtsam

    params = gtsam.PreintegrationCombinedParams(np.asarray(gravity_world, np.float64).reshape(3))
    I3 = np.eye(3)
    params.setGyroscopeCovariance(I3 * (noise.gyro_noise_density * noise_scale) ** 2)
    params.setAccelerometerCovariance(I3 * (noise.accel_noise_density * noise_scale) ** 2)
    params.setIntegrationCovariance(I3 * integration_sigma ** 2)
    params.setBiasOmegaCovariance(I3 * (noise.gyro_random_walk * bias_walk_scale) ** 2)
    params.setBiasAccCovariance(I3 * (noise.accel_random_walk * bias_walk_scale) ** 2)
    return params


def bias(gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 0.0)):
    import gtsam
    return gtsam.imuBias.ConstantBias(np.asarray(accel, np.float64), np.asarray(gyro, np.float64))


@dataclass
class ImuEvents:
    """Bad-input counts of the buffer."""

    bad_samples: int = 0        # NaN / inf / beyond any sensor range: dropped
    out_of_order: int = 0       # not after the previous sample: dropped
    gaps: int = 0               # holes longer than ``max_gap_s`` between samples


class ImuBuffer:
    """Time-ordered IMU samples (validated), integrated piecewise constant between times.

    Args:
        rate_hz: nominal rate (gap detection).
        max_gap_s: a hole longer than this between consecutive samples is a gap event.
        keep_s: samples older than this behind the newest are dropped.
    """

    def __init__(self, rate_hz: float = 200.0, max_gap_s: float | None = None, keep_s: float = 30.0) -> None:
        self.dt_nominal = 1.0 / float(rate_hz if rate_hz and rate_hz > 0 else 200.0)
        self.max_gap_ns = int(round((max_gap_s if max_gap_s is not None else 5.0 * self.dt_nominal) * 1e9))
        self.keep_ns = int(keep_s * 1e9)
        self.t = np.zeros(0, np.int64)
        self.w = np.zeros((0, 3))
        self.a = np.zeros((0, 3))
        self.events = ImuEvents()
        self.gap_spans: list[tuple[int, int]] = []   # (t_before, t_after) of each gap

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def last_ns(self) -> int | None:
        return int(self.t[-1]) if self.t.size else None

    def add(self, samples) -> int:
        """Append samples (``ImuSample`` or ``(t_ns, gyro, accel)``); returns how many were kept."""
        ts, ws, as_ = [], [], []
        last = self.last_ns
        for s in samples:
            if isinstance(s, ImuSample):
                t, w, a = s.timestamp_ns, s.gyro, s.accel
            else:
                t, w, a = s
            w = np.asarray(w, np.float64).reshape(-1)
            a = np.asarray(a, np.float64).reshape(-1)
            if (w.size != 3 or a.size != 3 or not (np.isfinite(w).all() and np.isfinite(a).all())
                    or np.abs(w).max() > MAX_GYRO or np.abs(a).max() > MAX_ACCEL):
                self.events.bad_samples += 1
                continue
            t = int(t)
            if last is not None and t <= last:
                self.events.out_of_order += 1
                continue
            if last is not None and t - last > self.max_gap_ns:
                self.events.gaps += 1
                self.gap_spans.append((last, t))
            ts.append(t)
            ws.append(w)
            as_.append(a)
            last = t
        if ts:
            self.t = np.concatenate([self.t, np.asarray(ts, np.int64)])
            self.w = np.concatenate([self.w, np.asarray(ws)])
            self.a = np.concatenate([self.a, np.asarray(as_)])
            cut = np.searchsorted(self.t, self.t[-1] - self.keep_ns)
            if cut > 0:
                self.t, self.w, self.a = self.t[cut:], self.w[cut:], self.a[cut:]
        return len(ts)

    def has_gap(self, t0_ns: int, t1_ns: int) -> bool:
        """Whether ``[t0, t1]`` is not covered without a gap (a hole, or no samples at its end)."""
        if not self.t.size or self.t[0] > t0_ns + self.max_gap_ns or self.t[-1] < t1_ns - self.max_gap_ns:
            return True
        return any(a < t1_ns and b > t0_ns for a, b in self.gap_spans)

    def pieces(self, t0_ns: int, t1_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Piecewise-constant ``(gyro (M,3), accel (M,3), dt (M,) s)`` covering ``[t0, t1)``.

        The piece before the first sample after ``t0`` uses the sample at or before ``t0``
        (or the first one); the time after the newest sample holds the newest one.
        """
        if t1_ns <= t0_ns or not self.t.size:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        i0 = max(int(np.searchsorted(self.t, t0_ns, side="right")) - 1, 0)
        i1 = int(np.searchsorted(self.t, t1_ns, side="left"))   # samples with t < t1
        i1 = max(i1, i0 + 1)
        idx = np.arange(i0, i1)
        starts = np.maximum(self.t[idx], t0_ns)
        ends = np.minimum(np.append(self.t[idx[1:]], t1_ns), t1_ns)
        dt = (ends - starts).astype(np.float64) * 1e-9
        keep = dt > 0
        return self.w[idx][keep], self.a[idx][keep], dt[keep]

    def integrate(self, pim, t0_ns: int, t1_ns: int) -> None:
        """Add the samples of ``[t0, t1)`` to a GTSAM preintegration object."""
        w, a, dt = self.pieces(t0_ns, t1_ns)
        for k in range(dt.size):
            pim.integrateMeasurement(a[k], w[k], float(dt[k]))

    def window(self, t0_ns: int, t1_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples with ``t0 <= t <= t1``: ``(t_ns, gyro, accel)``."""
        i0 = int(np.searchsorted(self.t, t0_ns, side="left"))
        i1 = int(np.searchsorted(self.t, t1_ns, side="right"))
        return self.t[i0:i1], self.w[i0:i1], self.a[i0:i1]


def gyro_rotation(buffer: ImuBuffer, t0_ns: int, t1_ns: int, gyro_bias=np.zeros(3)) -> np.ndarray:
    """``R_0^T R_1`` (3x3) of the body between two times from the gyro alone (bias removed)."""
    from smapkit.core.geometry import so3_exp

    w, _, dt = buffer.pieces(t0_ns, t1_ns)
    R = np.eye(3)
    for k in range(dt.size):
        R = R @ so3_exp((w[k] - gyro_bias) * dt[k])
    return R


def gravity_aligned_rotation(accel_mean: np.ndarray, gravity_world: np.ndarray) -> np.ndarray:
    """``world_R_body`` (yaw 0 about gravity) of a body at rest that reads ``accel_mean``.

    At rest the accelerometer reads ``-R^T g``, so ``R (-a/|a|) = g/|g|``: the smallest
    rotation taking the body's measured "down" onto the world's.
    """
    down_body = -np.asarray(accel_mean, np.float64) / max(np.linalg.norm(accel_mean), 1e-9)
    down_world = np.asarray(gravity_world, np.float64) / max(np.linalg.norm(gravity_world), 1e-9)
    return rotation_between(down_body, down_world)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation R with ``R a = b`` (unit vectors)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = np.linalg.norm(v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        K = _skew(axis)
        return np.eye(3) + 2 * K @ K
    K = _skew(v / s)
    theta = np.arctan2(s, c)
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
