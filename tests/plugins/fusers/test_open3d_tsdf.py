"""fuser=open3d on a ray-cast box room with a red sphere: geometry, colour, rendered depth."""
from __future__ import annotations

import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import invert_pose, make_pose, so3_exp
from smapkit.core.types import PinholeCamera
from smapkit_plugins.fusers.open3d_tsdf import SPEC, Open3DFuser, Open3DFuserConfig

CAMERA = PinholeCamera(160, 120, 120.0, 120.0, 79.5, 59.5)
VOXEL = 0.04
RED, GRAY = np.array([220, 30, 30]), np.array([128, 128, 128])
SPHERE_CENTRE, SPHERE_RADIUS = np.array([0.3, 0.1, 1.2]), 0.4


@pytest.fixture(scope="module")
def scene(box_room):
    """The shared box room (tests/plugins/conftest.py)."""
    return box_room


@pytest.fixture(scope="module")
def fused(scene) -> Open3DFuser:
    fuser = Open3DFuser(Open3DFuserConfig(voxel_size=VOXEL, sdf_trunc=3 * VOXEL, block_count=64))
    for pose in scene.views():
        image, depth = scene.render(pose)
        fuser.integrate(depth, image, CAMERA, pose)
    return fuser


def test_spec_and_defaults():
    assert SPEC.name == "open3d" and SPEC.target is Open3DFuser
    cfg = Open3DFuserConfig()
    assert (cfg.block_resolution, cfg.depth_min, cfg.depth_max, cfg.max_weight) == (8, 0.1, 5.0, 64.0)


def test_mesh_lies_on_the_true_surface(fused, scene):
    mesh = fused.extract_mesh()
    assert len(mesh) > 5000 and mesh.triangles.shape[1] == 3
    assert mesh.triangles.max() < len(mesh.vertices)
    dist = scene.distance(mesh.vertices)
    assert np.median(dist) < 0.1 * VOXEL
    assert np.percentile(dist, 99) < 0.5 * VOXEL


def test_colours_survive(fused, scene):
    mesh = fused.extract_mesh()
    assert mesh.vertex_colors.shape == mesh.vertices.shape
    assert mesh.vertex_colors.min() >= 0.0 and mesh.vertex_colors.max() <= 1.0
    to_sphere = np.abs(np.linalg.norm(mesh.vertices - SPHERE_CENTRE, axis=1) - SPHERE_RADIUS)
    sphere = to_sphere < 0.25 * VOXEL
    wall = to_sphere > 3 * VOXEL
    assert sphere.sum() > 200 and wall.sum() > 2000
    assert np.median(mesh.vertex_colors[sphere], axis=0) == pytest.approx(RED / 255, abs=0.03)
    assert np.median(mesh.vertex_colors[wall], axis=0) == pytest.approx(GRAY / 255, abs=0.01)


def test_rendered_depth_matches_ground_truth(fused, scene):
    pose = make_pose(so3_exp([0.05, 0.2, 0.0]), [0.05, 0.1, -0.7])  # between the fused views
    _, gt = scene.render(pose)
    depth = fused.render_depth(CAMERA, pose)
    assert depth.shape == (CAMERA.height, CAMERA.width) and depth.dtype == np.float32
    hit = depth > 0
    assert hit.mean() > 0.95
    err = np.abs(depth - gt)[hit & (gt > 0)]
    assert np.median(err) < 0.1 * VOXEL and np.percentile(err, 95) < 0.5 * VOXEL
    assert fused.render_depth(CAMERA, pose) is not depth  # cached scene, fresh array


def test_weights_are_clamped_and_gray_images_fuse(scene):
    fuser = Open3DFuser(Open3DFuserConfig(voxel_size=VOXEL, sdf_trunc=3 * VOXEL, max_weight=2.0,
                                          block_count=64))
    pose = scene.views()[2]
    image, depth = scene.render(pose)
    for _ in range(4):
        fuser.integrate(depth, image[..., 0], CAMERA, pose)
    assert fuser._grid.attribute("weight").numpy().max() == pytest.approx(2.0)
    colours = fuser.extract_mesh().vertex_colors
    assert np.allclose(colours[:, 0], colours[:, 1]) and np.allclose(colours[:, 1], colours[:, 2])


def test_depth_range_and_resolution_handling(scene):
    pose = scene.views()[2]
    image, depth = scene.render(pose)
    near = Open3DFuser(Open3DFuserConfig(voxel_size=VOXEL, depth_max=2.5, block_count=64))
    near.integrate(depth, image, CAMERA, pose)
    verts = near.extract_mesh().vertices
    assert len(verts) > 0
    assert (verts @ invert_pose(pose)[2, :3] + invert_pose(pose)[2, 3]).max() < 2.5 + 0.2
    half = Open3DFuser(Open3DFuserConfig(voxel_size=VOXEL, block_count=64))
    half.integrate(depth[::2, ::2], image, CAMERA, pose)  # camera rescaled, image resized
    small = CAMERA.scaled(80, 60)
    assert np.median(scene.distance(half.extract_mesh().vertices)) < 0.25 * VOXEL
    assert half.render_depth(small, pose).shape == (60, 80)


def test_empty_map():
    fuser = Open3DFuser(Open3DFuserConfig(block_count=16))
    assert len(fuser.extract_mesh()) == 0
    assert not fuser.render_depth(CAMERA, np.eye(4)).any()
    fuser.integrate(np.zeros((120, 160), np.float32), np.zeros((120, 160), np.uint8), CAMERA, np.eye(4))
    assert len(fuser.extract_mesh()) == 0


def test_depth_too_sparse_for_open3d_block_allocation_is_a_counted_skip(scene):
    pose = scene.views()[2]
    image, depth = scene.render(pose)
    sparse = np.zeros_like(depth)
    sparse[61, 81] = depth[61, 81]             # off Open3D's 4-pixel grid: it would abort
    fuser = Open3DFuser(Open3DFuserConfig(voxel_size=VOXEL, block_count=64))
    fuser.integrate(sparse, image, CAMERA, pose)
    assert fuser.skipped["frames_too_sparse"] == 1 and fuser.integrated == 0
    sparse[60, 80] = depth[60, 80]             # on the grid: fused
    fuser.integrate(sparse, image, CAMERA, pose)
    assert fuser.integrated == 1 and fuser.skipped["frames_too_sparse"] == 1


def test_bad_config():
    with pytest.raises(SmapkitError, match="device"):
        Open3DFuser(Open3DFuserConfig(device="TPU:7"))
    with pytest.raises(SmapkitError, match="depth_min"):
        Open3DFuser(Open3DFuserConfig(depth_min=6.0))
