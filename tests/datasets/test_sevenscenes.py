"""7-Scenes loader on a small seq-XX folder."""
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from smapkit.datasets.sevenscenes import SevenScenesConfig, SevenScenesDataset
from smapkit.core.errors import DataError
from smapkit.mapping.policy import is_rigid

#: a rotation error as in the public redkitchen seq-01 pose files (max |R^T R - I| 3.8e-4,
#: det - 1 = 4.9e-4; the real files reach 3.8e-4 and 5.4e-4): a pose's rotation times this
NEAR = np.eye(3) + np.array([[1.9e-4, 1e-4, 0.0], [1e-4, 1.5e-4, 0.0], [0.0, 0.0, 1.5e-4]])


def true_pose(n: int) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec([0.05 * n, -0.2, 0.3]).as_matrix()
    pose[:3, 3] = [0.05 * n, 0.1, 1.0]
    return pose


def write_pose(path: Path, pose: np.ndarray) -> None:
    np.savetxt(path, pose, fmt="%.7e", delimiter="\t")                # 7-Scenes' own format


def make_sequence(seq: Path, frames: int = 4) -> Path:
    seq.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for n in range(frames):
        stem = seq / f"frame-{n:06d}"
        cv2.imwrite(f"{stem}.color.png", rng.integers(0, 255, (480, 640, 3), np.uint8))
        depth = np.full((480, 640), 1500, np.uint16)
        depth[:, :100] = 65535                                  # 7-Scenes' "no depth"
        cv2.imwrite(f"{stem}.depth.png", depth)
        pose = np.eye(4)
        pose[2, 3] = 0.05 * n
        np.savetxt(f"{stem}.pose.txt", pose, fmt="%.6e", delimiter="\t")
    return seq


def test_reads_a_sequence(tmp_path):
    make_sequence(tmp_path / "chess" / "seq-01")
    ds = SevenScenesDataset(SevenScenesConfig(path=str(tmp_path / "chess"), sequence="seq-01"))
    cam = ds.rig.camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 525, 525, 320, 240)
    frames = list(ds)
    assert len(frames) == 4 and ds.skipped == {}
    d = frames[0].gt_depth
    assert (d[:, :100] == 0).all() and d[240, 200] == pytest.approx(1.5)
    assert frames[2].gt_world_T_cam[2, 3] == pytest.approx(0.1)
    assert frames[3].timestamp_ns == 100_000_000
    # the sequence folder itself works as the path too
    assert len(SevenScenesDataset(SevenScenesConfig(path=str(tmp_path / "chess" / "seq-01")))) == 4


def test_scene_folder_without_sequence_lists_the_sequences(tmp_path):
    make_sequence(tmp_path / "chess" / "seq-01", frames=1)
    make_sequence(tmp_path / "chess" / "seq-02", frames=1)
    with pytest.raises(DataError, match="seq-01, seq-02"):
        SevenScenesDataset(SevenScenesConfig(path=str(tmp_path / "chess")))


def test_missing_pose_and_image(tmp_path):
    seq = make_sequence(tmp_path / "seq-01")
    (seq / "frame-000001.pose.txt").unlink()
    (seq / "frame-000002.pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(DataError, match="frame-000002.pose.txt: 4x4 pose must hold"):
        SevenScenesDataset(SevenScenesConfig(path=str(seq)))
    (seq / "frame-000002.pose.txt").unlink()
    ds = SevenScenesDataset(SevenScenesConfig(path=str(seq)))
    assert len(ds) == 2 and ds.skipped == {"pose missing or invalid (frame skipped)": 2}


def test_colour_and_depth_cameras_follow_the_published_protocol(tmp_path):
    """Colour 525 (the DeepVideoMVS export's), depth 585 (7-Scenes' own, the Kinect's IR
    camera); ground-truth depth is resampled into the colour camera along the same rays."""
    seq = make_sequence(tmp_path / "seq-01", frames=2)
    u_d = np.arange(640)
    depth = np.tile((1000 + u_d).astype(np.uint16), (480, 1))   # depth pixel column u_d: 1 m + u_d mm
    cv2.imwrite(str(seq / "frame-000000.depth.png"), depth)
    ds = SevenScenesDataset(SevenScenesConfig(path=str(seq)))
    colour, sensor = ds.rig.camera, ds.depth_camera
    assert (colour.width, colour.height, colour.fx, colour.fy, colour.cx, colour.cy) == (640, 480, 525, 525, 320, 240)
    assert (sensor.width, sensor.height, sensor.fx, sensor.fy, sensor.cx, sensor.cy) == (640, 480, 585, 585, 320, 240)
    d = next(iter(ds)).gt_depth
    assert d.shape == (480, 640)
    u = np.arange(640)
    expected_col = np.round((u - 320) * 585 / 525 + 320)            # the depth pixel on each colour pixel's ray
    inside = (expected_col >= 0) & (expected_col <= 639)
    np.testing.assert_allclose(d[240, inside], (1000 + expected_col[inside]) / 1000, atol=1.5e-3)
    assert (d[240, ~inside] == 0).all() and inside.sum() < 600      # the colour view is the wider one
    # pixel pairing (the loader's old behaviour) is the depth camera set equal to the colour one
    same = SevenScenesDataset(SevenScenesConfig(path=str(seq), depth_fx=525, depth_fy=525))
    np.testing.assert_allclose(next(iter(same)).gt_depth, depth / 1000, atol=1e-6)


def test_real_pose_files_slightly_off_orthonormal_are_repaired(tmp_path, caplog):
    """redkitchen's pose files are orthonormal only to 4e-4; they load as rigid poses, with
    one log line for the whole sequence."""
    seq = make_sequence(tmp_path / "seq-01")
    for n in range(4):
        pose = true_pose(n)
        pose[:3, :3] = pose[:3, :3] @ NEAR
        assert np.abs(pose[:3, :3].T @ pose[:3, :3] - np.eye(3)).max() == pytest.approx(3.8e-4, rel=0.01)
        assert not is_rigid(pose)                                     # what stopped the newcomer's run
        write_pose(seq / f"frame-{n:06d}.pose.txt", pose)
    with caplog.at_level(logging.INFO, logger="smapkit.datasets"):
        ds = SevenScenesDataset(SevenScenesConfig(path=str(seq)))
    frames = list(ds)
    assert len(frames) == 4 and ds.skipped == {}
    for n, frame in enumerate(frames):
        assert is_rigid(frame.gt_world_T_cam, atol=1e-9)
        np.testing.assert_allclose(frame.gt_world_T_cam, true_pose(n), atol=1e-6)   # the nearest rotation
    notes = [r.getMessage() for r in caplog.records if "re-orthonormalised" in r.getMessage()]
    assert len(notes) == 1 and "4 rotations" in notes[0] and "3.8e-04" in notes[0], notes


@pytest.mark.parametrize("how", ["scaled", "sheared", "reflected", "last row"])
def test_a_pose_far_from_rigid_is_one_clear_error(tmp_path, how):
    seq = make_sequence(tmp_path / "seq-01")
    pose = true_pose(2)
    if how == "scaled":
        pose[:3, :3] *= 1.1
    elif how == "sheared":
        pose[:3, :3] = pose[:3, :3] @ np.array([[1, 0.05, 0], [0, 1, 0], [0, 0, 1]])
    elif how == "reflected":
        pose[:3, :3] = pose[:3, :3] @ np.diag([1, 1, -1])
    else:
        pose[3] = [0, 0, 0.5, 1]
    write_pose(seq / "frame-000002.pose.txt", pose)
    with pytest.raises(DataError, match=r"frame-000002.pose.txt: not a rigid pose") as err:
        SevenScenesDataset(SevenScenesConfig(path=str(seq)))
    assert "\n" not in str(err.value)


def test_maps_with_the_groundtruth_tracker_on_real_looking_pose_files(tmp_path):
    """End to end: a 7-Scenes sequence whose pose files are off orthonormal by 3.8e-4 maps
    with tracker=groundtruth (before, every frame was a "non-rigid pose" fault and the run
    stopped after 10)."""
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import run
    from smapkit.testing import small_sequence

    frames, synthetic = small_sequence()
    seq = tmp_path / "scene" / "seq-01"
    seq.mkdir(parents=True)
    for n, f in enumerate(frames[:16]):
        stem = seq / f"frame-{n:06d}"
        cv2.imwrite(f"{stem}.color.png", cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(f"{stem}.depth.png", np.round(f.gt_depth * 1000).astype(np.uint16))
        pose = f.gt_world_T_cam.copy()
        pose[:3, :3] = pose[:3, :3] @ NEAR
        write_pose(Path(f"{stem}.pose.txt"), pose)
    cam = synthetic.rig.camera
    intrinsics = [f"dataset.{p}{k}={getattr(cam, k)}" for p in ("", "depth_") for k in ("fx", "fy", "cx", "cy")]
    cfg = compose_config(["dataset=7scenes", f"dataset.path={seq}", *intrinsics, "tracker=groundtruth",
                          "mvs=planesweep", "mvs.width=64", "mvs.height=48", "mvs.num_planes=16",
                          "mvs.max_sources=3", "evaluation.reference_mesh=false"])
    metrics = run(cfg, tmp_path / "run")
    assert metrics["frames"] == 16 and metrics["mapped_keyframes"] > 0
    assert metrics["faults"]["failed_frames"] == 0
