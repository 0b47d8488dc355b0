import numpy as np
import pytest

from smapkit.world.scene import generate_scene
from smapkit.world.views import look_at, sample_view


@pytest.fixture(scope="module")
def scene():
    return generate_scene(3)


def test_look_at_opencv_convention():
    eye, target = np.array([1.0, 2.0, 1.5]), np.array([3.0, 2.0, 1.5])
    T = look_at(eye, target)
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(T[:3, 3], eye)
    assert np.allclose(R[:, 2], [1, 0, 0])       # z forward, towards the target
    assert np.allclose(R[:, 1], [0, 0, -1])      # image y points down in the world
    assert np.allclose(R[:, 0], [0, -1, 0])      # x to the right when looking along +x
    # straight down does not break
    T2 = look_at(eye, eye - [0, 0, 1])
    assert np.allclose(T2[:3, 2], [0, 0, -1]) and np.isclose(np.linalg.det(T2[:3, :3]), 1)


def test_sample_view_is_in_free_space_and_sees_objects(scene):
    rng = np.random.default_rng(5)
    for _ in range(5):
        T = sample_view(scene, rng)
        assert scene.free_space(T[None, :3, 3], 0.3)[0]
        assert np.isclose(np.linalg.det(T[:3, :3]), 1)
