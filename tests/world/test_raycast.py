"""The world's two ray casters agree: Open3D (Embree) and the brute-force torch one."""
from __future__ import annotations

import numpy as np
import pytest

from smapkit.world.raycast import INVALID_ID, Open3DRaycaster, TorchRaycaster, make_raycaster, raycaster_backend
from smapkit.world.scene import generate_scene


@pytest.fixture(scope="module")
def room():
    scene = generate_scene(seed=3)
    rng = np.random.default_rng(0)
    origins = (scene.room_min + (scene.room_max - scene.room_min) * rng.random((3000, 3))).astype(np.float32)
    dirs = (rng.normal(size=(3000, 3)) * 2).astype(np.float32)          # not unit: t is in their units
    return scene, np.concatenate([origins, dirs], 1)


def test_both_backends_find_the_same_hits(room):
    scene, rays = room
    a = Open3DRaycaster(scene.corners).cast_rays(rays)
    b = TorchRaycaster(scene.corners, device="cpu").cast_rays(rays)
    assert np.isfinite(a["t_hit"]).all() and np.isfinite(b["t_hit"]).all()   # inside a closed room
    np.testing.assert_allclose(b["t_hit"], a["t_hit"], atol=2e-5)
    same = a["primitive_ids"] == b["primitive_ids"]
    assert same.mean() > 0.98                    # the rest hit a shared edge or a coplanar twin
    np.testing.assert_allclose(b["primitive_uvs"][same], a["primitive_uvs"][same], atol=5e-4)   # grazing rays
    np.testing.assert_allclose(b["primitive_normals"][same], a["primitive_normals"][same], atol=1e-4)


def test_misses_and_occlusions_and_distances_agree(room):
    scene, rays = room
    a, b = Open3DRaycaster(scene.corners), TorchRaycaster(scene.corners, device="cpu")
    outward = rays.copy()
    outward[:, :3] = scene.room_max + 1.0        # outside the room, looking away from it
    outward[:, 3:] = np.abs(outward[:, 3:])
    miss = b.cast_rays(outward[:50])
    assert np.isinf(miss["t_hit"]).all() and (miss["primitive_ids"] == INVALID_ID).all()
    occluded = a.test_occlusions(rays, 1e-4, 0.5)
    assert 0.05 < occluded.mean() < 0.95         # the check can fail both ways
    np.testing.assert_array_equal(b.test_occlusions(rays, 1e-4, 0.5), occluded)
    np.testing.assert_allclose(b.compute_distance(rays[:500, :3]), a.compute_distance(rays[:500, :3]), atol=1e-5)


@pytest.mark.slow   # 15 s; the two backends' hits, misses and kernels agree in the tests above and below
def test_a_rendered_training_scene_is_the_same_with_either_backend(tmp_path, monkeypatch):
    import cv2

    from smapkit.world.training import TrainingConfig, write_scene

    config = TrainingConfig(scenes=1, frames_per_scene=2, width=64, height=48, seed=3)
    write_scene(tmp_path / "open3d", config, 0)
    monkeypatch.setenv("SMAPKIT_RAYCASTER", "torch")
    write_scene(tmp_path / "torch", config, 0)
    for n in range(2):
        np.testing.assert_array_equal(np.loadtxt(tmp_path / "torch" / "pose" / f"{n}.txt"),
                                      np.loadtxt(tmp_path / "open3d" / "pose" / f"{n}.txt"))
        da = cv2.imread(str(tmp_path / "open3d" / "depth" / f"{n}.png"), cv2.IMREAD_UNCHANGED).astype(int)
        db = cv2.imread(str(tmp_path / "torch" / "depth" / f"{n}.png"), cv2.IMREAD_UNCHANGED).astype(int)
        assert (da > 0).all() and np.abs(da - db).max() <= 1          # millimetres
        ia = cv2.imread(str(tmp_path / "open3d" / "color" / f"{n}.jpg")).astype(int)
        ib = cv2.imread(str(tmp_path / "torch" / "color" / f"{n}.jpg")).astype(int)
        assert np.abs(ia - ib).mean() < 0.5


def test_the_backend_follows_the_environment(monkeypatch):
    monkeypatch.setenv("SMAPKIT_RAYCASTER", "torch")
    corners = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]]], np.float32)
    assert isinstance(make_raycaster(corners), TorchRaycaster)
    monkeypatch.setenv("SMAPKIT_RAYCASTER", "open3d")
    assert isinstance(make_raycaster(corners), Open3DRaycaster)
    monkeypatch.setenv("SMAPKIT_RAYCASTER", "embree")
    with pytest.raises(ValueError, match="SMAPKIT_RAYCASTER='embree'"):
        raycaster_backend()


def test_the_compiled_kernels_give_the_eager_results(room):
    """What a GPU runs (``torch.compile`` fuses the per-pair arithmetic), here on the CPU."""
    scene, rays = room
    eager = TorchRaycaster(scene.corners, device="cpu", compile=False)
    fused = TorchRaycaster(scene.corners, device="cpu", compile=True)
    a, b = eager.cast_rays(rays[:500]), fused.cast_rays(rays[:500])
    np.testing.assert_allclose(b["t_hit"], a["t_hit"], atol=1e-5)
    assert (a["primitive_ids"] == b["primitive_ids"]).mean() > 0.98
    np.testing.assert_allclose(fused.compute_distance(rays[:200, :3]), eager.compute_distance(rays[:200, :3]), atol=1e-5)


def test_a_degenerate_triangle_is_its_edges():
    """A zero-area triangle (rooms have some) has no plane: rays miss it, distances are to its edges."""
    corners = np.array([[[0, 0, 0], [2, 0, 0], [1, 0, 0]]], np.float32)          # collinear
    rc = TorchRaycaster(corners, device="cpu")
    np.testing.assert_allclose(rc.compute_distance(np.array([[1.0, 0.5, 0.0], [3.0, 0.0, 0.0]])), [0.5, 1.0], atol=1e-6)
    assert np.isinf(rc.cast_rays(np.array([[1.0, 0.0, -1.0, 0.0, 0.0, 1.0]]))["t_hit"]).all()


def test_a_failing_compile_falls_back_to_the_eager_kernels(room, caplog):
    scene, rays = room
    rc = TorchRaycaster(scene.corners, device="cpu", compile=False)
    expected = rc.cast_rays(rays[:100])["t_hit"]

    def broken(*args):
        raise RuntimeError("no C++ compiler")

    rc.compiled, rc._hit_fn, rc._dist_fn = True, broken, broken
    np.testing.assert_array_equal(rc.cast_rays(rays[:100])["t_hit"], expected)
    assert not rc.compiled and "torch.compile failed (no C++ compiler)" in caplog.text
    rc.compiled, rc._dist_fn = True, broken
    assert rc.compute_distance(rays[:5, :3]).shape == (5,) and not rc.compiled
