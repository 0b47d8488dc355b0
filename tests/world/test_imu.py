import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from smapkit.core.types import ImuNoise
from smapkit.world.imu import GRAVITY_WORLD, simulate_imu
from smapkit.world.scene import SceneConfig, generate_scene
from smapkit.world.trajectory import TrajectoryConfig, make_trajectory


class _Spin:
    """world_R_body(t) = Rz(rate t) R0 at a fixed point (a turntable)."""

    def __init__(self, rate: float, R0: np.ndarray) -> None:
        self.rate, self.R0, self.t_end = rate, R0, 1e9

    def pose(self, t):
        t = np.atleast_1d(t)
        T = np.tile(np.eye(4), (len(t), 1, 1))
        T[:, :3, :3] = Rotation.from_rotvec(np.outer(t * self.rate, [0, 0, 1])).as_matrix() @ self.R0
        T[:, :3, 3] = [1.0, 2.0, 1.5]
        return T

    def velocity_world(self, t):
        return np.zeros((len(np.atleast_1d(t)), 3))


R0 = Rotation.from_euler("xyz", [20, -35, 80], degrees=True).as_matrix()


def test_at_rest_measures_gravity_only():
    ts, gyro, accel, bg, ba = simulate_imu(_Spin(0.0, R0), 7, 2.0, None)
    assert len(ts) == 401 and ts[0] == 7 and np.all(np.diff(ts) == 5_000_000)
    np.testing.assert_allclose(gyro, 0.0, atol=1e-12)
    np.testing.assert_allclose(accel, np.tile(R0.T @ [0, 0, 9.81], (401, 1)), atol=1e-9)
    assert np.all(bg == 0) and np.all(ba == 0)


def test_constant_rotation_gives_constant_rate():
    rate = np.radians(90.0)
    tr = _Spin(rate, R0)
    ts, gyro, accel, _, _ = simulate_imu(tr, 0, 1.0, None)
    np.testing.assert_allclose(gyro, np.tile(R0.T @ [0, 0, rate], (len(ts), 1)), atol=1e-9)
    R = tr.pose(np.arange(len(ts)) * 0.005)[:, :3, :3]
    np.testing.assert_allclose(accel, np.einsum("nji,j->ni", R, -GRAVITY_WORLD), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(accel, axis=1), 9.81, atol=1e-9)


def test_noise_and_bias_levels():
    noise = ImuNoise()
    ts, gyro, accel, bg, ba = simulate_imu(_Spin(0.0, np.eye(3)), 0, 100.0, noise,
                                           np.random.default_rng(1))
    n = len(ts)
    assert n == 20001
    white_g = gyro - bg
    white_a = accel - ba - [0, 0, 9.81]
    np.testing.assert_allclose(white_g.std(0), noise.gyro_noise_density * np.sqrt(200), rtol=0.05)
    np.testing.assert_allclose(white_a.std(0), noise.accel_noise_density * np.sqrt(200), rtol=0.05)
    np.testing.assert_allclose(np.diff(bg, axis=0).std(0), noise.gyro_random_walk * np.sqrt(0.005), rtol=0.05)
    np.testing.assert_allclose(np.diff(ba, axis=0).std(0), noise.accel_random_walk * np.sqrt(0.005), rtol=0.05)


@pytest.fixture(scope="module")
def scene():
    return generate_scene(seed=1, config=SceneConfig())


def test_matches_analytic_rates(scene):
    tr = make_trajectory(scene, TrajectoryConfig(difficulty="medium", duration_s=5.0), seed=2)
    ts, gyro, accel, _, _ = simulate_imu(tr, 0, 5.0, None)
    t = np.arange(len(ts)) * 0.005
    mid = t + 0.0025
    np.testing.assert_allclose(gyro, tr.angular_velocity_body(mid), atol=2e-4)
    R = tr.pose(t)[:, :3, :3]
    f = np.einsum("nji,nj->ni", R, tr.acceleration_world(mid) - GRAVITY_WORLD)
    np.testing.assert_allclose(accel, f, atol=1e-3)


def _preintegration_errors(tr, duration: float, starts_s) -> np.ndarray:
    """Max position (m) and rotation (deg) error of GTSAM 1 s predictions from GT states."""
    import gtsam   # a base dependency: missing is an error, not a skip
    ts, gyro, accel, _, _ = simulate_imu(tr, 0, duration, None)
    t = (ts - ts[0]) * 1e-9
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setAccelerometerCovariance(np.eye(3) * 1e-6)
    params.setGyroscopeCovariance(np.eye(3) * 1e-6)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    zero = gtsam.imuBias.ConstantBias()
    errors = []
    for start in starts_s:
        k0 = int(round(start / 0.005))
        pim = gtsam.PreintegratedImuMeasurements(params, zero)
        for k in range(k0, k0 + 200):
            pim.integrateMeasurement(accel[k], gyro[k], t[k + 1] - t[k])
        T0, T1 = tr.pose(t[k0]), tr.pose(t[k0 + 200])
        state = gtsam.NavState(gtsam.Rot3(T0[:3, :3]), gtsam.Point3(*T0[:3, 3]), tr.velocity_world(t[k0]))
        pred = pim.predict(state, zero)
        dp = np.linalg.norm(np.asarray(pred.position()) - T1[:3, 3])
        dR = pred.attitude().matrix().T @ T1[:3, :3]
        errors.append((dp, np.degrees(Rotation.from_matrix(dR).magnitude())))
    return np.max(np.asarray(errors), axis=0)


@pytest.mark.parametrize("difficulty", ["easy", "medium", "difficult"])
def test_gtsam_preintegration_reproduces_groundtruth(scene, difficulty):
    tr = make_trajectory(scene, TrajectoryConfig(difficulty=difficulty, duration_s=8.0), seed=4)
    pos_err, rot_err = _preintegration_errors(tr, 8.0, [0.0, 1.3, 2.9, 4.4, 6.5])
    assert pos_err < 2e-3, pos_err
    assert rot_err < 0.01, rot_err
