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

    from smapkit import runner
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
    assert "sensor depth" in out["mesh"]["reference"] and out["mesh"]["fscore"] > 0.5
    cfg.evaluation.reference_mesh = False
    assert "mesh" not in runner.score(cfg, dataset, views, None, [], mesh)
