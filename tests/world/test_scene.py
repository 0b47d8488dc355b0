import numpy as np
import pytest

from smapkit.world import materials
from smapkit.world.scene import SceneConfig, generate_scene


@pytest.fixture(scope="module")
def scene():
    return generate_scene(3)


def test_same_seed_same_scene(scene):
    again = generate_scene(3)
    assert np.array_equal(scene.corners, again.corners)
    assert np.array_equal(scene.uvs, again.uvs)
    assert np.array_equal(scene.tri_material, again.tri_material)
    assert np.array_equal(scene.light_pos, again.light_pos)
    assert len(scene.materials) == len(again.materials)
    for a, b in zip(scene.materials, again.materials):
        assert np.array_equal(a.levels[0], b.levels[0])
    other = generate_scene(4)
    assert other.corners.shape != scene.corners.shape or not np.array_equal(other.corners, scene.corners)


def test_room_is_furnished_and_light(scene):
    cfg = SceneConfig()
    lo, hi = scene.room_min, scene.room_max
    size = hi - lo
    assert np.all(size >= np.array(cfg.room_size_min) - 1e-9) and np.all(size <= np.array(cfg.room_size_max) + 1e-9)
    assert lo[2] == 0.0
    assert 2_000 < scene.num_triangles < 100_000
    furniture = [o for o in scene.objects if not o[0].startswith("wall:")]
    assert len(furniture) >= cfg.num_objects // 2
    assert len(scene.light_pos) == cfg.num_lights
    # everything stays inside the room's box
    pts = scene.corners.reshape(-1, 3)
    assert np.all(pts >= lo - 1e-4) and np.all(pts <= hi + 1e-4)
    assert scene.tri_material.max() < len(scene.materials)
    names = {m.name for m in scene.materials}
    assert len(names) >= 6  # varied materials, not one texture everywhere


def test_mesh_matches_triangles(scene):
    mesh = scene.mesh()
    assert mesh.triangles.shape == (scene.num_triangles, 3)
    assert mesh.vertices.shape[0] < 3 * scene.num_triangles  # corners are shared
    assert mesh.vertex_colors.shape == mesh.vertices.shape
    assert mesh.vertex_colors.min() >= 0 and mesh.vertex_colors.max() <= 1
    tri = mesh.vertices[mesh.triangles]
    assert np.allclose(tri, scene.corners, atol=1e-5)


def _surface_samples(scene, n, rng):
    c = scene.corners.astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    idx = rng.choice(len(c), n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    t = c[idx]
    return t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])


def test_free_space_is_clear_of_surfaces(scene):
    rng = np.random.default_rng(0)
    margin = 0.3
    pts = rng.uniform(scene.room_min - 0.5, scene.room_max + 0.5, (4000, 3))
    free = scene.free_space(pts, margin)
    assert free.dtype == bool and free.shape == (4000,)
    assert 0.05 < free.mean() < 0.9
    # outside the room or within margin of a wall: never free
    inner = np.all((pts >= scene.room_min + margin) & (pts <= scene.room_max - margin), axis=1)
    assert not free[~inner].any()
    # inside a furniture box: never free
    for name, lo, hi in scene.objects:
        if not name.startswith("wall:"):
            assert not free[np.all((pts > lo) & (pts < hi), axis=1)].any()
    # independent check: no surface sample lies within the margin of a free point
    surf = _surface_samples(scene, 200_000, rng)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(surf).query(pts[free])
    assert d.min() > margin - 0.03  # sampling spacing tolerance
    # and points close to a surface are not free
    near = surf[:500] + rng.normal(0, 0.05, (500, 3))
    assert not scene.free_space(near, margin).any()


def test_empty_room_and_no_photos(monkeypatch):
    monkeypatch.setattr(materials, "photo_names", lambda kind=None: ())
    s = generate_scene(0, SceneConfig(num_objects=0, num_lights=1, num_pictures=(0, 0), num_windows=(0, 0),
                                      clutter=0.0))
    assert not any(m.photo for m in s.materials)
    assert len(s.light_pos) == 1
    assert s.num_triangles > 12


def test_scene_pickles_without_the_open3d_scene(scene):
    import pickle

    scene.raycasting_scene()
    copy = pickle.loads(pickle.dumps(scene))
    assert copy._rc is None and np.array_equal(copy.corners, scene.corners)
    p = np.array([[0.0, 0.0, 1.2]])
    assert copy.free_space(p)[0] == scene.free_space(p)[0]
