"""fuser=torch_tsdf on the ray-cast box room: geometry, colour, rendering, options, bad input,
save / load / resampling."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import invert_pose
from smapkit_plugins.fusers.open3d_tsdf import Open3DFuser, Open3DFuserConfig
from smapkit_plugins.fusers.torch_tsdf import SPEC
from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFConfig, TorchTSDFFuser

VOXEL = 0.04
CONFIG = TorchTSDFConfig(voxel_size=VOXEL, sdf_trunc=3 * VOXEL)


def fuse(room, fuser, poses=None):
    for pose in poses if poses is not None else room.views():
        image, depth = room.render(pose)
        fuser.integrate(depth, image, room.camera, pose)
    return fuser


@pytest.fixture(scope="module")
def fused(box_room) -> TorchTSDFFuser:
    return fuse(box_room, TorchTSDFFuser(CONFIG))


def test_spec_and_paper_block_size():
    assert SPEC.name == "torch_tsdf" and SPEC.config is TorchTSDFConfig
    cfg = TorchTSDFConfig()
    assert (cfg.block_resolution, cfg.depth_min, cfg.depth_max, cfg.max_weight, cfg.device) == \
        (8, 0.1, 5.0, 64.0, "cpu")


def test_mesh_lies_on_the_surface_with_its_colours(fused, box_room):
    mesh = fused.extract_mesh()
    assert len(mesh) > 5000 and mesh.triangles.max() < len(mesh.vertices)
    dist = box_room.distance(mesh.vertices)
    assert np.median(dist) < 0.1 * VOXEL and np.percentile(dist, 99) < 0.5 * VOXEL
    to_sphere = np.abs(np.linalg.norm(mesh.vertices - box_room.sphere_centre, axis=1) - box_room.sphere_radius)
    sphere, wall = to_sphere < 0.25 * VOXEL, to_sphere > 3 * VOXEL
    assert np.median(mesh.vertex_colors[sphere], axis=0) == pytest.approx(box_room.red / 255, abs=0.03)
    assert np.median(mesh.vertex_colors[wall], axis=0) == pytest.approx(box_room.gray / 255, abs=0.01)


@pytest.mark.parametrize("render", ["mesh", "volume"])
def test_rendered_depth_and_normals(fused, box_room, render):
    pose = box_room.between_views()
    camera = box_room.camera.scaled(80, 60)
    _, gt = box_room.render(pose, camera)
    fuser = fused if render == "mesh" else TorchTSDFFuser(replace(CONFIG, render="volume"))
    if render == "volume":
        fuser.grid = fused.grid
    depth = fuser.render_depth(camera, pose)
    assert depth.shape == gt.shape and depth.dtype == np.float32
    hit = depth > 0
    assert hit.mean() > 0.95
    err = np.abs(depth - gt)[hit & (gt > 0)]
    assert np.median(err) < 0.1 * VOXEL and np.percentile(err, 95) < 0.5 * VOXEL
    if render == "volume":
        _, normals = fuser.render(camera, pose, normals=True)
        facing = (normals[hit] @ invert_pose(pose)[2, :3])       # camera z of world normals
        assert np.median(facing) < -0.5                          # they face the camera


def test_weights_are_capped_and_confidence_weights(box_room):
    pose = box_room.views()[2]
    image, depth = box_room.render(pose)
    capped = TorchTSDFFuser(replace(CONFIG, max_weight=2.0))
    for _ in range(4):
        capped.integrate(depth, image[..., 0], box_room.camera, pose)
    assert float(capped.grid.weight.max()) == pytest.approx(2.0)
    colours = capped.extract_mesh().vertex_colors
    assert np.allclose(colours[:, 0], colours[:, 1])
    weighted = TorchTSDFFuser(replace(CONFIG, confidence_weight=True, min_confidence=0.3))
    confidence = np.full(depth.shape, 0.5, np.float32)
    confidence[:, :40] = 0.1                                       # left quarter below min_confidence
    weighted.integrate(depth, image, box_room.camera, pose, confidence=confidence)
    assert float(weighted.grid.weight.max()) == pytest.approx(0.5)
    full = TorchTSDFFuser(CONFIG)
    full.integrate(depth, image, box_room.camera, pose)
    assert len(weighted.extract_mesh().triangles) < 0.9 * len(full.extract_mesh().triangles)


def test_depth_edge_filter_drops_occlusion_boundaries(box_room):
    pose = box_room.views()[2]
    image, depth = box_room.render(pose)
    edged = TorchTSDFFuser(replace(CONFIG, edge_threshold=0.05))
    edged.integrate(depth, image, box_room.camera, pose)
    plain = TorchTSDFFuser(CONFIG)
    plain.integrate(depth, image, box_room.camera, pose)
    assert 0 < float((edged.grid.weight > 0).sum()) < float((plain.grid.weight > 0).sum())


def bad_frames(room):
    pose = room.views()[2]
    image, depth = room.render(pose)
    nan = depth.copy()
    nan[:60] = np.nan
    yield "nan", nan, pose, False
    inf = depth.copy()
    inf[:, :30] = np.inf
    yield "inf", inf, pose, False
    yield "negative", -depth, pose, True
    yield "zeros", np.zeros_like(depth), pose, True
    bent = pose.copy()
    bent[:3, :3] *= 1.5
    yield "non-rigid pose", depth, bent, True
    nan_pose = pose.copy()
    nan_pose[0, 3] = np.nan
    yield "nan pose", depth, nan_pose, True


@pytest.mark.parametrize("make", [lambda: TorchTSDFFuser(CONFIG),
                                  lambda: Open3DFuser(Open3DFuserConfig(voxel_size=VOXEL, sdf_trunc=3 * VOXEL,
                                                                        block_count=64))],
                         ids=["torch_tsdf", "open3d"])
def test_bad_frames_are_skipped_or_cleaned_and_never_corrupt_the_map(box_room, make):
    good = fuse(box_room, make())
    reference = good.extract_mesh()
    fuser = fuse(box_room, make())
    image = box_room.render(box_room.views()[2])[0]
    for name, depth, pose, whole_frame in bad_frames(box_room):
        before = sum(fuser.skipped.get(k, 0) for k in ("frames_bad_pose", "frames_no_valid_depth"))
        fuser.integrate(depth, image, box_room.camera, pose)
        after = sum(fuser.skipped.get(k, 0) for k in ("frames_bad_pose", "frames_no_valid_depth"))
        assert after == before + int(whole_frame), name
    assert fuser.skipped["pixels_nonfinite_depth"] == 60 * 160 + 30 * 120
    assert fuser.skipped["pixels_negative_depth"] > 0
    mesh = fuser.extract_mesh()
    assert np.isfinite(mesh.vertices).all()
    assert np.percentile(box_room.distance(mesh.vertices), 99) < 0.5 * VOXEL
    assert abs(len(mesh.triangles) - len(reference.triangles)) < 0.05 * len(reference.triangles)


@pytest.mark.parametrize("make", [lambda: TorchTSDFFuser(CONFIG), lambda: Open3DFuser(Open3DFuserConfig())],
                         ids=["torch_tsdf", "open3d"])
def test_malformed_calls_are_one_line_errors(box_room, make):
    fuser = make()
    pose = box_room.views()[2]
    image, depth = box_room.render(pose)
    with pytest.raises(SmapkitError, match="aspect ratio"):
        fuser.integrate(depth[:, :100], image, box_room.camera, pose)
    with pytest.raises(SmapkitError, match="HxW"):
        fuser.integrate(depth[None], image, box_room.camera, pose)
    with pytest.raises(SmapkitError, match="image must be"):
        fuser.integrate(depth, image[..., :2], box_room.camera, pose)
    with pytest.raises(SmapkitError, match="focal"):
        fuser.integrate(depth, image, replace(box_room.camera, fx=0.0), pose)


def test_bad_config():
    with pytest.raises(SmapkitError, match="device"):
        TorchTSDFFuser(TorchTSDFConfig(device="tpu:7"))
    with pytest.raises(SmapkitError, match="depth_min"):
        TorchTSDFFuser(TorchTSDFConfig(depth_min=6.0))
    with pytest.raises(SmapkitError, match="render"):
        TorchTSDFFuser(TorchTSDFConfig(render="magic"))


def test_empty_map(box_room):
    fuser = TorchTSDFFuser(TorchTSDFConfig())
    assert len(fuser.extract_mesh()) == 0
    assert not fuser.render_depth(box_room.camera, np.eye(4)).any()
    assert not fuser.render(box_room.camera, np.eye(4))[0].any()


def test_save_load_and_resample(fused, box_room, tmp_path):
    written = fused.save(tmp_path / "run")
    assert written == tmp_path / "run" / "map.npz" and written.is_file()
    loaded = TorchTSDFFuser(CONFIG)
    loaded.load(tmp_path / "run")
    assert torch.equal(loaded.grid.tsdf[: len(loaded.grid)], fused.grid.tsdf[: len(fused.grid)])
    assert len(loaded.extract_mesh().triangles) == len(fused.extract_mesh().triangles)
    assert TorchTSDFFuser.from_file(written).config == CONFIG
    with pytest.raises(SmapkitError, match="voxel_size"):
        TorchTSDFFuser(replace(CONFIG, voxel_size=0.05)).load(written)
    (tmp_path / "junk.npz").write_bytes(b"not a map")
    with pytest.raises(SmapkitError, match="not a torch_tsdf map"):
        TorchTSDFFuser(CONFIG).load(tmp_path / "junk.npz")
    coarse = fused.resampled(2 * VOXEL)
    mesh = coarse.extract_mesh()
    assert coarse.config.voxel_size == 2 * VOXEL and len(mesh.triangles) > 500
    assert np.median(box_room.distance(mesh.vertices)) < 0.2 * VOXEL


def test_open3d_save_and_load(box_room, tmp_path):
    cfg = Open3DFuserConfig(voxel_size=VOXEL, sdf_trunc=3 * VOXEL, block_count=64)
    fuser = fuse(box_room, Open3DFuser(cfg))
    fuser.save(tmp_path)
    loaded = Open3DFuser(cfg)
    loaded.load(tmp_path)
    assert len(loaded.extract_mesh().triangles) == len(fuser.extract_mesh().triangles)
    with pytest.raises(SmapkitError, match="voxel_size"):
        Open3DFuser(Open3DFuserConfig(voxel_size=0.05, block_count=64)).load(tmp_path)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu(fused, box_room):
    gpu = fuse(box_room, TorchTSDFFuser(replace(CONFIG, device="cuda")))
    assert len(gpu.grid) == len(fused.grid)
    a, b = fused.extract_mesh(), gpu.extract_mesh()
    assert abs(len(a.triangles) - len(b.triangles)) <= 0.001 * len(a.triangles)


def test_map_consistency_drops_points_floating_in_known_free_space(box_room):
    pose = box_room.views()[2]
    image, depth = box_room.render(pose)
    fuser = TorchTSDFFuser(replace(CONFIG, map_consistency=0.9, consistency_weight=2.0))
    for _ in range(3):
        fuser.integrate(depth, image, box_room.camera, pose)
    assert fuser.skipped.get("pixels_contradicting_map", 0) == 0      # consistent views pass
    floating = depth.copy()
    floating[40:80, 60:100] -= 0.15                                    # a patch 15 cm in front of the wall
    fuser.integrate(floating, image, box_room.camera, pose)
    assert fuser.skipped["pixels_contradicting_map"] >= 0.8 * 40 * 40
    dist = box_room.distance(fuser.extract_mesh().vertices)
    assert np.percentile(dist, 99) < 0.5 * VOXEL                       # no surface at the patch
