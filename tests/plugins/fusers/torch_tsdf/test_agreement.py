"""Agreement checks at small size (the benchmark runs them at full size):
torch_tsdf and open3d meshes of the same input agree to F > 0.95 at 1 cm, and fused
ground-truth depth gives F > 0.95 at 5 cm against the synthetic world's true surface."""
import numpy as np
import pytest

from smapkit.evaluation.mesh import evaluate_mesh
from smapkit.evaluation.reference import mesh_agreement
from smapkit.testing import small_sequence
from smapkit_plugins.fusers.open3d_tsdf import Open3DFuser
from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFFuser


@pytest.fixture(scope="module")
def fused():
    frames, dataset = small_sequence()
    views = frames[::4]
    fusers = {"torch_tsdf": TorchTSDFFuser(), "open3d": Open3DFuser()}
    for fuser in fusers.values():
        for f in views:
            fuser.integrate(f.gt_depth, f.image, f.camera, f.gt_world_T_cam)
    return fusers, views, dataset


def test_the_two_fusers_agree_at_1cm(fused):
    fusers, _, _ = fused
    agreement = mesh_agreement(fusers["torch_tsdf"].extract_mesh(), fusers["open3d"].extract_mesh(),
                               threshold=0.01, samples=50_000)
    assert agreement["fscore"] > 0.95


@pytest.mark.parametrize("name", ["torch_tsdf", "open3d"])
def test_fused_ground_truth_depth_matches_the_true_surface_at_5cm(fused, name):
    fusers, views, dataset = fused
    scores = evaluate_mesh(fusers[name].extract_mesh(), dataset.groundtruth_points(), n_samples=50_000,
                           threshold=0.05, cameras=[v.camera for v in views],
                           world_T_cams=np.stack([v.gt_world_T_cam for v in views]),
                           depth_maps=[v.gt_depth for v in views])
    assert scores["fscore"] > 0.95
