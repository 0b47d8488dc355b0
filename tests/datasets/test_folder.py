"""Folder loader: the real hololens_office excerpt and a user's own layout mistakes (on a
folder rendered here, and on the real excerpt where ``../shared`` exists)."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from smapkit.datasets.folder import FolderConfig, FolderDataset, depth_agreement
from smapkit.errors import DataError


@pytest.fixture
def office(shared_data) -> Path:
    return shared_data / "hololens_office"


def test_hololens_frames_intrinsics_and_depth_units(office):
    ds = FolderDataset(FolderConfig(path=str(office)))
    assert len(ds) == 150 and ds.skipped == {}
    cam = ds.rig.camera
    K = np.loadtxt(office / "K.txt")
    assert (cam.width, cam.height) == (540, 360)
    np.testing.assert_allclose(cam.K, K)
    assert cam.fx == pytest.approx(495.5677570093457)
    frames = []
    for frame in ds:
        frames.append(frame)
        if len(frames) == 3:
            break
    f = frames[0]
    assert f.image.shape == (360, 540, 3) and f.image.dtype == np.uint8
    assert f.gt_depth.dtype == np.float32
    valid = f.gt_depth[f.gt_depth > 0]
    assert 0.5 < np.median(valid) < 5.0                       # millimetres -> metres
    assert valid.max() < 10.0
    assert frames[1].timestamp_ns - frames[0].timestamp_ns == round(1e9 / 30)
    np.testing.assert_allclose(f.gt_world_T_cam.ravel(), np.loadtxt(office / "poses.txt")[0])


def test_hololens_neighbouring_depths_agree_with_the_poses(office):
    ds = FolderDataset(FolderConfig(path=str(office), start=10, stride=7, max_frames=21))
    frames = list(ds)
    cam = ds.rig.camera
    given, inverted = [], []
    for a, b in zip(frames, frames[1:]):                      # 7 frames apart: real motion
        given.append(depth_agreement(a.gt_depth, b.gt_depth, cam, a.gt_world_T_cam, b.gt_world_T_cam))
        inverted.append(depth_agreement(a.gt_depth, b.gt_depth, cam, np.linalg.inv(a.gt_world_T_cam),
                                        np.linalg.inv(b.gt_world_T_cam)))
    assert np.median(given) > 0.8                             # README: > 90 % within 5 cm for neighbours
    assert np.median(inverted) < 0.5 * np.median(given)       # the check can tell the conventions apart


@pytest.fixture(scope="module")
def rendered_folder(tmp_path_factory) -> Path:
    """A folder-layout recording generated here: 50 frames of the synthetic world (real
    rendered images and depth, camera-to-world poses), so the bad-input tests below hold on
    a fresh clone without ``../shared``."""
    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset

    ds = SyntheticDataset(SyntheticConfig(width=96, height=72, duration_s=5.0, fps=10.0, difficulty="difficult",
                                          imu_noise=False,
                                          cache_dir=str(tmp_path_factory.mktemp("cache"))))
    root = tmp_path_factory.mktemp("rendered")
    (root / "images").mkdir()
    (root / "depth").mkdir()
    poses = []
    for frame in ds:
        name = f"{frame.index:05d}.png"
        cv2.imwrite(str(root / "images" / name), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / name), np.round(frame.gt_depth * 1000).astype(np.uint16))
        poses.append(frame.gt_world_T_cam.reshape(-1))
    np.savetxt(root / "poses.txt", np.array(poses))
    np.savetxt(root / "K.txt", ds.rig.camera.K)
    return root


@pytest.fixture(params=["rendered", "hololens"])
def source(request) -> Path:
    """The folder the layout tests borrow frames from: generated, or the real excerpt."""
    if request.param == "rendered":
        return request.getfixturevalue("rendered_folder")
    return request.getfixturevalue("office")


def _copy_layout(office: Path, root: Path, frames: int = 12) -> Path:
    """A user folder: the first frames of ``office`` (a source folder), linked."""
    (root / "images").mkdir(parents=True)
    (root / "depth").mkdir()
    names = sorted(p.name for p in (office / "images").iterdir())[:frames]
    for n in names:
        (root / "images" / n).symlink_to(office / "images" / n)
        (root / "depth" / n).symlink_to(office / "depth" / n)
    (root / "K.txt").write_text((office / "K.txt").read_text())
    poses = np.loadtxt(office / "poses.txt")[:frames]
    np.savetxt(root / "poses.txt", poses)
    return root


def test_inverted_poses_are_refused_and_can_be_read(source, tmp_path):
    root = _copy_layout(source, tmp_path / "mine", frames=40)
    poses = np.loadtxt(root / "poses.txt").reshape(-1, 4, 4)
    np.savetxt(root / "poses.txt", np.linalg.inv(poses).reshape(-1, 16))   # a COLMAP-style mistake
    with pytest.raises(DataError, match="look world-to-camera"):
        FolderDataset(FolderConfig(path=str(root)))
    ds = FolderDataset(FolderConfig(path=str(root), pose_convention="world_to_camera"))
    np.testing.assert_allclose(ds.records[5].gt_world_T_cam, poses[5], atol=1e-9)
    assert len(FolderDataset(FolderConfig(path=str(root), check_poses=False))) == 40


def test_user_layout_mistakes(source, tmp_path):
    root = _copy_layout(source, tmp_path / "mine")
    with pytest.raises(DataError, match="expected layout"):
        FolderDataset(FolderConfig(path=str(tmp_path / "missing")))
    np.savetxt(root / "poses.txt", np.loadtxt(root / "poses.txt")[:-1])
    with pytest.raises(DataError, match="11 poses for 12 images"):
        FolderDataset(FolderConfig(path=str(root)))
    bad = np.loadtxt(source / "poses.txt")[:12]
    bad[3, 0] = 5.0                                            # not a rotation
    np.savetxt(root / "poses.txt", bad)
    with pytest.raises(DataError, match="poses.txt:4: not a rigid"):
        FolderDataset(FolderConfig(path=str(root)))
    (root / "poses.txt").unlink()
    assert FolderDataset(FolderConfig(path=str(root))).groundtruth_trajectory() is None
    (root / "K.txt").unlink()
    with pytest.raises(DataError, match="K.txt: missing 3x3 intrinsics"):
        FolderDataset(FolderConfig(path=str(root)))


def test_missing_and_corrupt_files(source, tmp_path):
    root = _copy_layout(source, tmp_path / "mine", frames=5)
    names = sorted(p.name for p in (root / "images").iterdir())
    (root / "depth" / names[1]).unlink()
    (root / "images" / names[3]).unlink()
    (root / "images" / names[3]).write_bytes(b"not a png")
    ds = FolderDataset(FolderConfig(path=str(root)))
    frames = list(ds)
    assert [f.gt_depth is None for f in frames] == [False, True, False, False]
    assert ds.skipped == {"depth map missing (frame kept without depth)": 1,
                          "unreadable image (frame skipped)": 1}


def test_depth_not_in_millimetres(tmp_path):
    root = tmp_path / "f"
    (root / "images").mkdir(parents=True)
    (root / "depth").mkdir()
    (root / "K.txt").write_text("50 0 32\n0 50 24\n0 0 1\n")
    for i in range(2):
        cv2.imwrite(str(root / "images" / f"{i:03d}.png"), np.zeros((48, 64, 3), np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i:03d}.png"), np.full((48, 64), 25000, np.uint16))
    with pytest.raises(DataError, match="000.png: median depth 25.000 m"):
        FolderDataset(FolderConfig(path=str(root)))
    cv2.imwrite(str(root / "depth" / "000.png"), np.full((48, 64, 3), 20, np.uint8))
    with pytest.raises(DataError, match="16-bit"):
        FolderDataset(FolderConfig(path=str(root)))
