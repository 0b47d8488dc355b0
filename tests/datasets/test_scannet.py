"""ScanNet loader on a small export-layout folder (and smapkit's training export)."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from smapkit.datasets.scannet import ScannetConfig, ScannetDataset
from smapkit.core.errors import DataError

K_COLOR = np.array([[116.96, 0, 64.63, 0], [0, 116.96, 48.99, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
K_DEPTH = np.array([[57.76, 0, 31.89, 0], [0, 57.76, 23.84, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def make_scannet(root: Path, frames: int = 5, depth_mm: int = 2000, bad_pose: int | None = None) -> Path:
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True)
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", K_COLOR)
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", K_DEPTH)
    rng = np.random.default_rng(0)
    for n in range(frames):
        cv2.imwrite(str(root / "color" / f"{n}.jpg"), rng.integers(0, 255, (96, 128, 3), np.uint8))
        depth = np.full((48, 64), depth_mm, np.uint16)
        depth[:5] = 0
        cv2.imwrite(str(root / "depth" / f"{n}.png"), depth)
        pose = np.eye(4)
        pose[0, 3] = 0.1 * n
        if n == bad_pose:
            pose[:] = -np.inf
        np.savetxt(root / "pose" / f"{n}.txt", pose)
    return root


def test_depth_resolution_mode(tmp_path):
    ds = ScannetDataset(ScannetConfig(path=str(make_scannet(tmp_path / "scene0000_00", frames=12))))
    cam = ds.rig.camera
    assert (cam.width, cam.height, cam.fx, cam.cx) == (64, 48, 57.76, 31.89)
    frames = list(ds)
    assert [f.index for f in frames] == list(range(12))
    assert frames[0].image.shape == (48, 64, 3) and frames[0].gt_depth.shape == (48, 64)
    assert frames[0].gt_depth[10, 10] == pytest.approx(2.0) and frames[0].gt_depth[0, 0] == 0
    assert frames[3].gt_world_T_cam[0, 3] == pytest.approx(0.3)
    assert frames[10].timestamp_ns == round(10 * 1e9 / 30)    # frame N at N / 30 s
    times, poses = ds.groundtruth_trajectory()
    assert len(times) == 12 and poses.shape == (12, 4, 4)


def test_color_resolution_mode(tmp_path):
    ds = ScannetDataset(ScannetConfig(path=str(make_scannet(tmp_path / "s")), resolution="color", fps=10))
    frame = next(iter(ds))
    assert (ds.rig.camera.width, ds.rig.camera.fx) == (128, 116.96)
    assert frame.image.shape == (96, 128, 3) and frame.gt_depth.shape == (96, 128)
    assert (frame.gt_depth[:10] == 0).all() and frame.gt_depth[20, 20] == pytest.approx(2.0)
    assert list(ds)[1].timestamp_ns == 100_000_000


def test_invalid_pose_is_a_counted_skip(tmp_path):
    ds = ScannetDataset(ScannetConfig(path=str(make_scannet(tmp_path / "s", bad_pose=2))))
    assert len(ds) == 4 and ds.skipped == {"invalid pose, inf/nan (frame skipped)": 1}
    assert [r.image_path.stem for r in ds.records] == ["0", "1", "3", "4"]


def test_missing_calibration_and_layout(tmp_path):
    with pytest.raises(DataError, match="colour folder not found"):
        ScannetDataset(ScannetConfig(path=str(tmp_path)))
    root = make_scannet(tmp_path / "s")
    (root / "intrinsic" / "intrinsic_color.txt").unlink()
    with pytest.raises(DataError, match="intrinsic_color.txt: missing intrinsics"):
        ScannetDataset(ScannetConfig(path=str(root)))


def test_depth_in_tum_units_is_refused(tmp_path):
    # a 3 m scene stored at 5000 units per metre reads as 15 m of "millimetres"
    with pytest.raises(DataError, match="implausible"):
        ScannetDataset(ScannetConfig(path=str(make_scannet(tmp_path / "s", depth_mm=15000))))


def test_corrupt_depth_keeps_the_frame(tmp_path):
    root = make_scannet(tmp_path / "s", frames=3)
    (root / "depth" / "1.png").write_bytes(b"garbage")
    ds = ScannetDataset(ScannetConfig(path=str(root)))
    frames = list(ds)
    assert len(frames) == 3 and frames[1].gt_depth is None
    assert ds.skipped == {"unreadable depth map (frame kept without depth)": 1}


def test_reads_the_synthetic_training_export(tmp_path):
    from smapkit.world.training import TrainingConfig, write_scene   # base dependencies only: no skip

    config = TrainingConfig(scenes=1, frames_per_scene=4, width=64, height=48)
    scene = write_scene(tmp_path, config, 0)
    ds = ScannetDataset(ScannetConfig(path=str(scene), fps=config.fps))
    frames = list(ds)
    assert len(frames) == 4 and ds.skipped == {}
    assert frames[0].image.shape == (48, 64, 3) and frames[0].gt_depth.shape == (48, 64)
    assert ds.rig.camera.fx == pytest.approx(0.6099 * 64, rel=1e-4)
    assert all(f.gt_world_T_cam is not None for f in frames)


#: a rotation error as in real exported pose files (7-Scenes redkitchen: max |R^T R - I| 3.8e-4)
NEAR = np.eye(3) + np.array([[1.9e-4, 1e-4, 0.0], [1e-4, 1.5e-4, 0.0], [0.0, 0.0, 1.5e-4]])


def test_pose_files_slightly_off_orthonormal_load_as_rigid_poses(tmp_path):
    from scipy.spatial.transform import Rotation

    from smapkit.mapping.policy import is_rigid

    root = make_scannet(tmp_path / "s", frames=3)
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_rotvec([0.3, -0.1, 0.2]).as_matrix()
    truth[:3, 3] = [1.0, 2.0, 0.5]
    off = truth.copy()
    off[:3, :3] = truth[:3, :3] @ NEAR
    assert not is_rigid(off)
    np.savetxt(root / "pose" / "1.txt", off)
    ds = ScannetDataset(ScannetConfig(path=str(root)))
    pose = ds.records[1].gt_world_T_cam
    assert is_rigid(pose, atol=1e-9)
    np.testing.assert_allclose(pose, truth, atol=1e-9)


def test_a_pose_file_far_from_rigid_is_one_clear_error(tmp_path):
    root = make_scannet(tmp_path / "s", frames=3)
    scaled = np.diag([1.1, 1.1, 1.1, 1.0])
    np.savetxt(root / "pose" / "2.txt", scaled)
    with pytest.raises(DataError, match=r"pose/2.txt: not a rigid pose.*R\^T R"):
        ScannetDataset(ScannetConfig(path=str(root)))


def test_depth_maps_read_on_demand_match_the_stream(tmp_path):
    from smapkit.testing import check_depth_on_demand

    check_depth_on_demand(ScannetDataset(ScannetConfig(path=str(make_scannet(tmp_path / "scene0000_00", frames=3)), depth_max_m=1.9)))
