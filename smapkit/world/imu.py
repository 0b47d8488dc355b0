"""A synthetic IMU derived from a :class:`~smapkit.world.trajectory.Trajectory`.

Discretisation (chosen so that standard piecewise-constant preintegration is exact):
sample ``k`` at ``t_k`` stands for the interval ``[t_k, t_k + dt]``, the way GTSAM's
``integrateMeasurement(acc_k, gyro_k, t_{k+1} - t_k)`` uses it:

- ``gyro_k = Log(R_k^T R_{k+1}) / dt``: the mean body angular rate over the interval
  (equal to ``angular_velocity_body`` up to O(dt^2); exact for a constant rate).
- ``accel_k = R_k^T ((v_{k+1} - v_k) / dt - g)``: the mean specific force, expressed in the
  body frame at ``t_k`` (equal to ``R^T (a - g)`` up to O(dt)).

Integrating these with constant values per interval reproduces rotation and velocity
exactly and position to O(dt^2) (the trapezoid rule): over 1 s at 200 Hz the noiseless
IMU preintegrated by GTSAM matches the ground truth to micrometres. Point samples of the
analytic rates at ``t_k`` would leave a first-order error of several millimetres per second
on fast paths.

Noise follows EuRoC's continuous-time model (``smapkit.core.types.ImuNoise``): white noise with
``sigma_d = density * sqrt(rate)`` and biases doing a random walk with
``sigma = random_walk * sqrt(dt)`` per step. The initial biases are drawn from
``N(0, gyro_bias0_sigma)`` and ``N(0, accel_bias0_sigma)``.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from smapkit.core.types import ImuNoise

GRAVITY_WORLD = np.array([0.0, 0.0, -9.81])


def simulate_imu(trajectory, t0_ns: int, duration_s: float, noise: ImuNoise | None = None,
                 rng: np.random.Generator | None = None, rate_hz: float | None = None,
                 gyro_bias0_sigma: float = 0.005, accel_bias0_sigma: float = 0.05):
    """IMU samples at ``rate_hz`` (default ``noise.rate_hz`` or 200) over ``[0, duration_s]``.

    Args:
        trajectory: gives ``pose(t)`` (world_T_body) and ``velocity_world(t)`` for
            ``t`` up to ``duration_s + dt`` (its ``t_end``).
        t0_ns: timestamp of trajectory time 0.
        noise: densities; None gives a noiseless IMU with zero biases.
        rng: random generator for the noise (default: seeded with 0).

    Returns:
        timestamps_ns (N,) int64, gyro (N, 3) rad/s, accel (N, 3) m/s^2, gyro_bias (N, 3),
        accel_bias (N, 3), with ``N = floor(duration_s * rate) + 1`` and
        ``timestamps_ns[k] = t0_ns + k * round(1e9 / rate)``.
    """
    rate = float(rate_hz if rate_hz is not None else (noise.rate_hz if noise is not None else 200.0))
    dt_ns = int(round(1e9 / rate))
    dt = dt_ns * 1e-9
    n = int(np.floor(duration_s / dt + 1e-9)) + 1
    t = np.arange(n + 1) * dt
    t_end = getattr(trajectory, "t_end", None)
    if t_end is not None and t[-1] > t_end + 1e-9:
        raise ValueError(f"trajectory ends at {t_end:.3f} s; the IMU needs it up to {t[-1]:.3f} s")
    T = trajectory.pose(t)
    R = T[:, :3, :3]
    v = trajectory.velocity_world(t)
    dR = np.einsum("nji,njk->nik", R[:-1], R[1:])                  # R_k^T R_{k+1}
    gyro = Rotation.from_matrix(dR).as_rotvec() / dt
    f_world = (v[1:] - v[:-1]) / dt - GRAVITY_WORLD
    accel = np.einsum("nji,nj->ni", R[:-1], f_world)               # R_k^T f
    stamps = int(t0_ns) + np.arange(n, dtype=np.int64) * dt_ns
    gyro_bias = np.zeros((n, 3))
    accel_bias = np.zeros((n, 3))
    if noise is not None:
        rng = rng if rng is not None else np.random.default_rng(0)
        gyro_bias = _random_walk(rng, n, gyro_bias0_sigma, noise.gyro_random_walk * np.sqrt(dt))
        accel_bias = _random_walk(rng, n, accel_bias0_sigma, noise.accel_random_walk * np.sqrt(dt))
        gyro = gyro + gyro_bias + rng.normal(0.0, noise.gyro_noise_density * np.sqrt(rate), (n, 3))
        accel = accel + accel_bias + rng.normal(0.0, noise.accel_noise_density * np.sqrt(rate), (n, 3))
    return stamps, gyro, accel, gyro_bias, accel_bias


def _random_walk(rng: np.random.Generator, n: int, sigma0: float, sigma_step: float) -> np.ndarray:
    """(n, 3) walk starting at N(0, sigma0) with N(0, sigma_step) increments."""
    steps = rng.normal(0.0, sigma_step, (n, 3))
    steps[0] = rng.normal(0.0, sigma0, 3)
    return np.cumsum(steps, axis=0)
