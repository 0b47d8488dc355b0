"""Reference meshes fused from sensor depth, cached; the runner's mesh scores state them."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from smapkit.datasets.folder import FolderConfig, FolderDataset
from smapkit.evaluation.reference import ReferenceParams, sensor_depth_reference
from smapkit.testing import small_sequence

PARAMS = ReferenceParams(voxel_size=0.03, sdf_trunc=0.09, max_frames=8)


def write_folder(root: Path, frames, with_depth: bool = True) -> Path:
    """A ``dataset=folder`` recording of synthetic frames (depth in mm, camera-to-world poses)."""
    (root / "images").mkdir(parents=True)
    if with_depth:
        (root / "depth").mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(root / "images" / f"{i:05d}.png"), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
        if with_depth:
            cv2.imwrite(str(root / "depth" / f"{i:05d}.png"), np.round(f.gt_depth * 1000).astype(np.uint16))
    np.savetxt(root / "poses.txt", np.stack([f.gt_world_T_cam.reshape(-1) for f in frames]))
    np.savetxt(root / "K.txt", frames[0].camera.K)
    return root


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    frames, synthetic = small_sequence()
    root = write_folder(tmp_path_factory.mktemp("rec") / "room", frames[::4])
    return FolderDataset(FolderConfig(path=str(root))), synthetic


def test_reference_lies_on_the_true_surface_and_is_cached(recording, tmp_path):
    from scipy.spatial import cKDTree

    dataset, synthetic = recording
    ref = sensor_depth_reference(dataset, tmp_path, PARAMS)
    assert ref is not None and ref.path.is_file() and ref.path.parent == tmp_path / "reference"
    assert "sensor depth" in ref.description and "3 cm voxels" in ref.description
    dist, _ = cKDTree(synthetic.groundtruth_points()).query(ref.points)
    assert len(ref.points) > 1000 and np.median(dist) < 0.02
    again = sensor_depth_reference(dataset, tmp_path, PARAMS)
    assert again.path == ref.path and np.array_equal(again.points, ref.points)
    other = sensor_depth_reference(dataset, tmp_path, ReferenceParams(voxel_size=0.04, sdf_trunc=0.12,
                                                                      max_frames=8))
    assert other.path != ref.path                                     # parameters are in the key


def test_no_depth_no_reference(tmp_path):
    frames, _ = small_sequence()
    root = write_folder(tmp_path / "rgb_only", frames[:3], with_depth=False)
    assert sensor_depth_reference(FolderDataset(FolderConfig(path=str(root))), tmp_path, PARAMS) is None


def test_runner_scores_real_data_against_the_reference(recording, tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    from smapkit.mapping import runner
    from smapkit.evaluation import reference

    dataset, _ = recording
    monkeypatch.setattr(reference, "ReferenceParams", lambda: PARAMS)
    monkeypatch.setenv("SMAPKIT_CACHE", str(tmp_path))
    frames = list(dataset)
    views = [(f.timestamp_ns, f.camera, f.gt_world_T_cam, f.gt_depth) for f in frames]
    mesh = reference.fuse_reference_mesh(dataset, ReferenceParams(voxel_size=0.05, sdf_trunc=0.15))
    cfg = OmegaConf.create({"evaluation": {"depth_max": None, "mesh_samples": 20000, "mesh_threshold": 0.05,
                                           "trajectory_align": "se3", "reference_mesh": True}, "seed": 0})
    out = runner.score(cfg, dataset, views, None, [], mesh)
    # measured F 0.972 on this sequence (a reference 2 % too deep gives 0.60); limit 0.9
    assert "sensor depth" in out["mesh"]["reference"] and out["mesh"]["fscore"] > 0.9, out["mesh"]
    cfg.evaluation.reference_mesh = False
    assert "mesh" not in runner.score(cfg, dataset, views, None, [], mesh)


def test_the_cache_key_covers_the_intrinsics(recording, tmp_path):
    """The same depth and poses with other intrinsics fuse another reference, not the cached one."""
    import shutil

    dataset, _ = recording
    ref = sensor_depth_reference(dataset, tmp_path, PARAMS)
    other_root = tmp_path / "room_other_K"
    shutil.copytree(dataset.root, other_root)
    K = np.loadtxt(other_root / "K.txt")
    K[0, 0] *= 1.1
    K[1, 1] *= 1.1
    np.savetxt(other_root / "K.txt", K)
    other = sensor_depth_reference(FolderDataset(FolderConfig(path=str(other_root))), tmp_path, PARAMS)
    assert other.path != ref.path
    assert len(other.points) != len(ref.points) or not np.allclose(other.points, ref.points)


def test_the_reference_back_projects_with_the_depth_camera(tmp_path):
    """Depth rendered with intrinsics A (``K_depth.txt``), images with B (``K.txt``), both at the
    same pose (7-Scenes' Kinect setup): the frames' depth is B's and the reference lies on the
    true surface, which it does only if the depth is back-projected with A."""
    from scipy.spatial import cKDTree

    from smapkit.core.o3d import open3d
    from smapkit.core.geometry import raycast_depth
    from smapkit.core.types import PinholeCamera

    o3d = open3d()
    frames, synthetic = small_sequence()
    frames = frames[::4]
    B = frames[0].camera
    A = PinholeCamera(B.width, B.height, B.fx * 1.15, B.fy * 1.15, B.cx + 2.0, B.cy - 1.5)  # cf. 585 vs 525
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(
        o3d.io.read_triangle_mesh(str(synthetic.mav0 / "mesh0" / "data.ply"))))
    root = write_folder(tmp_path / "kinect", frames)
    for i, f in enumerate(frames):
        depth_a = raycast_depth(scene, A, f.gt_world_T_cam)
        cv2.imwrite(str(root / "depth" / f"{i:05d}.png"), np.round(depth_a * 1000).astype(np.uint16))
    np.savetxt(root / "K_depth.txt", A.K)
    dataset = FolderDataset(FolderConfig(path=str(root)))
    for f, g in zip(frames, dataset):                       # the depth is on the colour camera's grid
        both = (f.gt_depth > 0) & (g.gt_depth > 0)
        assert both.mean() > 0.7 and np.median(np.abs(g.gt_depth[both] - f.gt_depth[both])) < 0.01
    ref = sensor_depth_reference(dataset, tmp_path, PARAMS)
    dist, _ = cKDTree(synthetic.groundtruth_points()).query(ref.points)
    assert len(ref.points) > 1000 and np.median(dist) < 0.02


def test_the_fuser_is_a_plugin_named_by_config_and_in_the_cache_key(recording):
    """The reference fuser is built through the registry (smapkit/evaluation imports no plugin);
    its name and whole config are in the cache key and its name in the description."""
    import ast
    import dataclasses

    from smapkit.core.errors import SmapkitError
    from smapkit.evaluation import reference
    from smapkit.mapping.config import EvaluationOptions

    for path in Path(reference.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.startswith("smapkit_plugins") for n in names), f"{path.name} imports {names}"
    assert EvaluationOptions().reference_fuser == ReferenceParams().fuser == "torch_tsdf"
    dataset, _ = recording
    config = reference.fuser_config(PARAMS)
    assert type(config).__name__ == "TorchTSDFConfig"
    assert (config.voxel_size, config.sdf_trunc, config.depth_min, config.depth_max) == (0.03, 0.09, 0.1, 5.0)
    key, frames = reference._fingerprint(dataset, PARAMS, 1, config)
    assert frames > 0
    assert reference._fingerprint(dataset, PARAMS, 1, dataclasses.replace(config, max_weight=32.0))[0] != key
    open3d = dataclasses.replace(PARAMS, fuser="open3d")
    assert reference._fingerprint(dataset, open3d, 1, reference.fuser_config(open3d))[0] != key
    assert "open3d, 3 cm voxels" in reference.describe(open3d, frames)
    with pytest.raises(SmapkitError):
        reference.fuser_config(dataclasses.replace(PARAMS, fuser="no_such_fuser"))
