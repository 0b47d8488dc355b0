import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from smapkit.core.types import PinholeCamera
from smapkit.world.render import Renderer
from smapkit.world.scene import SceneConfig, generate_scene
from smapkit.world.trajectory import BODY_T_CAM, LEVELS, TrajectoryConfig, make_trajectory


@pytest.fixture(scope="module")
def scene():
    return generate_scene(seed=0, config=SceneConfig())


@pytest.fixture(scope="module")
def trajectories(scene):
    return {d: make_trajectory(scene, TrajectoryConfig(difficulty=d, duration_s=15.0), seed=3)
            for d in LEVELS}


def test_derivatives_are_exact(trajectories):
    tr = trajectories["difficult"]
    t = np.linspace(0.3, 14.7, 40)
    h = 1e-5
    v_fd = (tr.position(t + h) - tr.position(t - h)) / (2 * h)
    a_fd = (tr.velocity_world(t + h) - tr.velocity_world(t - h)) / (2 * h)
    R0, R1 = tr.pose(t - h)[:, :3, :3], tr.pose(t + h)[:, :3, :3]
    w_fd = Rotation.from_matrix(np.einsum("nji,njk->nik", R0, R1)).as_rotvec() / (2 * h)
    np.testing.assert_allclose(tr.velocity_world(t), v_fd, atol=1e-6)
    np.testing.assert_allclose(tr.acceleration_world(t), a_fd, atol=1e-5)
    np.testing.assert_allclose(tr.angular_velocity_body(t), w_fd, atol=1e-6)
    assert np.abs(tr.angular_velocity_body(t)).max() > 0.1      # it really rotates


def test_scalar_and_array_calls_agree(trajectories):
    tr = trajectories["easy"]
    T = tr.pose(np.array([1.0, 2.5]))
    assert T.shape == (2, 4, 4) and tr.pose(2.5).shape == (4, 4)
    np.testing.assert_allclose(T[1], tr.pose(2.5))
    np.testing.assert_allclose(tr.camera_pose(2.5), tr.pose(2.5) @ BODY_T_CAM)
    R = T[0, :3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_body_T_cam_is_euroc_like():
    R = BODY_T_CAM[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    assert not np.allclose(BODY_T_CAM, np.eye(4), atol=1e-2)
    # EuRoC cam0: camera y (down) along -body x, camera z (forward) along body z.
    assert R[0, 1] < -0.99 and R[2, 2] > 0.99
    assert 0.03 < np.linalg.norm(BODY_T_CAM[:3, 3]) < 0.1


def test_stays_in_free_space_and_is_smooth(scene, trajectories):
    for d, tr in trajectories.items():
        t = np.arange(0.0, tr.t_end, 0.01)
        cam = tr.camera_pose(t)
        assert scene.free_space(cam[:, :3, 3], margin=0.25).all(), d
        step = np.linalg.norm(np.diff(cam[:, :3, 3], axis=0), axis=1)
        assert step.max() < 0.05, d                               # < 5 m/s, no jumps
        dR = np.einsum("nji,njk->nik", cam[:-1, :3, :3], cam[1:, :3, :3])
        assert np.degrees(Rotation.from_matrix(dR).magnitude()).max() < 2.5, d


def test_speeds_and_rates_follow_difficulty(trajectories):
    stats = {d: tr.stats() for d, tr in trajectories.items()}
    for d, target in (("easy", 0.4), ("medium", 0.8), ("difficult", 1.3)):
        assert abs(stats[d]["mean_speed_mps"] - target) < 0.15 * target, stats[d]
    assert stats["easy"]["p95_rate_dps"] < stats["medium"]["p95_rate_dps"] < stats["difficult"]["p95_rate_dps"]
    assert 8 < stats["easy"]["p95_rate_dps"] < 30
    assert 40 < stats["difficult"]["p95_rate_dps"] < 130


def test_camera_looks_at_geometry(scene, trajectories):
    camera = PinholeCamera(64, 48, 39.0, 39.0, 31.5, 23.5)
    renderer = Renderer(scene)
    for d, tr in trajectories.items():
        valid, near = [], []
        for t in np.linspace(0.0, tr.duration_s, 8):
            depth = renderer.render_depth(camera, tr.camera_pose(t))
            valid.append((depth > 0).mean())
            near.append(np.median(depth[depth > 0]))
        assert np.mean(valid) > 0.9, d
        assert np.min(near) > 0.3, d                   # not staring at a wall from 10 cm


def test_deterministic_and_seeded(scene):
    cfg = TrajectoryConfig(duration_s=4.0)
    a = make_trajectory(scene, cfg, seed=5).pose(np.linspace(0, 4, 9))
    b = make_trajectory(scene, cfg, seed=5).pose(np.linspace(0, 4, 9))
    c = make_trajectory(scene, cfg, seed=6).pose(np.linspace(0, 4, 9))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1


def test_unknown_difficulty(scene):
    with pytest.raises(ValueError, match="difficulty"):
        make_trajectory(scene, TrajectoryConfig(difficulty="insane"))
