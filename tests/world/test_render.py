import numpy as np
import pytest

from smapkit.core.types import PinholeCamera
from smapkit.world import image_stats
from smapkit.world.render import PhotometricConfig, Renderer
from smapkit.world.scene import SceneConfig, generate_scene
from smapkit.world.views import look_at, sample_view

CAM = PinholeCamera(160, 120, 130.0, 130.0, 79.5, 59.5)


@pytest.fixture(scope="module")
def scene():
    return generate_scene(11)


@pytest.fixture(scope="module")
def renderer(scene):
    return Renderer(scene)


@pytest.fixture(scope="module")
def poses(scene):
    rng = np.random.default_rng(1)
    return [sample_view(scene, rng) for _ in range(3)]


def test_depth_matches_analytic_wall_and_floor():
    """An empty room: z-depth of the far wall and of the floor equal their plane distances."""
    cfg = SceneConfig(num_objects=0, num_pictures=(0, 0), num_windows=(0, 0), clutter=0.0)
    scene = generate_scene(8, cfg)
    door = [(lo, hi) for name, lo, hi in scene.objects if name == "wall:door"]
    assert not door or door[0][1][0] < scene.room_max[0] - 0.1, "test needs the +x wall free of the door"
    r = Renderer(scene)
    eye = np.array([0.0, 0.0, 1.2]) + 0.1 * (scene.room_min + scene.room_max)
    eye[2] = 1.2
    T = look_at(eye, eye + [1.0, 0.0, 0.0])           # camera z = world +x: wall at x = room_max[0]
    depth = r.render_depth(CAM, T)
    assert depth.shape == (CAM.height, CAM.width) and depth.dtype == np.float32
    wall = scene.room_max[0] - eye[0]
    centre = depth[50:70, 70:90]
    # things on the wall (door, shelves, lamps) stand a few cm proud of it at most
    assert np.median(np.abs(centre - wall)) < 1e-4
    assert np.all(depth <= wall + 1e-4) and np.all(depth > 0)
    # bottom rows see the floor: z-depth = height / (v - cy) * fy
    v = np.arange(CAM.height, dtype=np.float64)
    floor = eye[2] * CAM.fy / np.maximum(v - CAM.cy, 1e-9)
    rows = v > CAM.cy + CAM.fy * eye[2] / wall + 2        # rows whose rays reach the floor before the wall
    err = np.abs(depth[rows] - floor[rows, None])
    assert np.mean(err < 1e-3 * floor[rows, None]) > 0.7


def test_render_shapes_and_not_degenerate(renderer, poses):
    for T in poses:
        rgb, depth = renderer.render(CAM, T)
        assert rgb.shape == (CAM.height, CAM.width, 3) and rgb.dtype == np.uint8
        assert depth.dtype == np.float32 and np.all(depth > 0)
        gray = rgb.mean(axis=2)
        assert 40 < gray.mean() < 200 and gray.std() > 15
        assert (gray >= 254).mean() < 0.3 and (gray <= 1).mean() < 0.3
        assert image_stats.fast_per_10k(image_stats.to_analysis_gray(rgb)) > 1
        assert np.array_equal(depth, renderer.render_depth(CAM, T))


def test_noiseless_is_deterministic_and_noise_is_small(renderer, poses):
    a, _ = renderer.render(CAM, poses[0])
    b, _ = renderer.render(CAM, poses[0])
    assert np.array_equal(a, b)
    n1, _ = renderer.render(CAM, poses[0], np.random.default_rng(0))
    n2, _ = renderer.render(CAM, poses[0], np.random.default_rng(0))
    n3, _ = renderer.render(CAM, poses[0], np.random.default_rng(1))
    assert np.array_equal(n1, n2) and not np.array_equal(n1, n3)
    # exposure jitter scales brightness; the structure stays (high correlation)
    c = np.corrcoef(a.ravel().astype(float), n3.ravel().astype(float))[0, 1]
    assert c > 0.9


def test_shadows_only_remove_light(scene, poses):
    lit = Renderer(scene, PhotometricConfig(shadows=False))
    shad = Renderer(scene, PhotometricConfig(shadows=True, shadow_stride=1))
    fast = Renderer(scene, PhotometricConfig(shadows=True, shadow_stride=2))
    for T in poses:
        r0, _ = lit.radiance(CAM, T)
        r1, _ = shad.radiance(CAM, T)
        r2, _ = fast.radiance(CAM, T)
        assert np.all(r1 <= r0 + 1e-5)
        assert (r1 < r0 * 0.95).mean() > 0.01          # some pixels are in shadow
        rel = np.abs(r2 - r1).max(axis=2) / (r1.max(axis=2) + 1e-6)
        assert (rel > 0.01).mean() < 0.01               # strided shadows agree with exact ones


def test_motion_blur_smooths_along_motion(scene, poses):
    blur = Renderer(scene, PhotometricConfig(motion_blur=True, exposure_time_s=0.02))
    T = poses[0]
    sharp, _ = blur.render(CAM, T)
    twist = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2.0])   # 2 rad/s yaw: ~5 px of blur
    moved, depth = blur.render(CAM, T, velocity_world_T_cam=twist)
    g0 = image_stats.mean_gradient(image_stats.to_analysis_gray(sharp))
    g1 = image_stats.mean_gradient(image_stats.to_analysis_gray(moved))
    assert g1 < 0.9 * g0
    # the 4x4 time derivative of world_T_cam gives the same result
    W = np.array([[0, -2.0, 0], [2.0, 0, 0], [0, 0, 0]])
    dT = np.zeros((4, 4))
    dT[:3, :3] = W @ T[:3, :3]
    moved2, _ = blur.render(CAM, T, velocity_world_T_cam=dT)
    assert np.abs(moved2.astype(int) - moved.astype(int)).max() <= 1
