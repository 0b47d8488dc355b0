"""Folder loader: the real hololens_office excerpt and a user's own layout mistakes (on a
folder rendered here, and on the real excerpt where ``../shared`` exists)."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from smapkit.datasets.folder import FolderConfig, FolderDataset, depth_agreement
from smapkit.core.errors import DataError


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


#: a rotation error as in real pose files (7-Scenes redkitchen: max |R^T R - I| 3.8e-4)
NEAR = np.eye(3) + np.array([[1.9e-4, 1e-4, 0.0], [1e-4, 1.5e-4, 0.0], [0.0, 0.0, 1.5e-4]])


def test_poses_slightly_off_orthonormal_load_as_rigid_poses(source, tmp_path):
    from smapkit.mapping.policy import is_rigid

    root = _copy_layout(source, tmp_path / "mine")
    truth = np.loadtxt(root / "poses.txt").reshape(-1, 4, 4)
    off = truth.copy()
    off[:, :3, :3] = truth[:, :3, :3] @ NEAR
    assert not any(is_rigid(p) for p in off)
    np.savetxt(root / "poses.txt", off.reshape(-1, 16))
    ds = FolderDataset(FolderConfig(path=str(root)))
    for r, t in zip(ds.records, truth):
        assert is_rigid(r.gt_world_T_cam, atol=1e-9)
        np.testing.assert_allclose(r.gt_world_T_cam, t, atol=1e-4)   # the source's own error is ~1e-5
    sheared = truth.copy()
    sheared[5, :3, :3] = truth[5, :3, :3] @ np.array([[1, 0.05, 0], [0, 1, 0], [0, 0, 1]])
    np.savetxt(root / "poses.txt", sheared.reshape(-1, 16))
    with pytest.raises(DataError, match=r"poses.txt:6: not a rigid pose"):
        FolderDataset(FolderConfig(path=str(root)))


def test_k_depth_gives_a_depth_camera_and_depth_in_the_colour_camera(tmp_path):
    """Depth from another camera (K_depth.txt, another size) at the colour camera's pose is
    resampled onto the colour image along the same rays."""
    root = tmp_path / "f"
    (root / "images").mkdir(parents=True)
    (root / "depth").mkdir()
    K = np.array([[50, 0, 31.7], [0, 52, 23.9], [0, 0, 1]])
    K_depth = np.array([[40, 0, 19.3], [0, 41, 14.2], [0, 0, 1]])
    np.savetxt(root / "K.txt", K)
    np.savetxt(root / "K_depth.txt", K_depth)
    v_d, u_d = np.mgrid[0:30, 0:40]
    depth = (1000 + 10 * u_d + v_d).astype(np.uint16)               # each depth pixel its own value
    for i in range(2):
        cv2.imwrite(str(root / "images" / f"{i:03d}.png"), np.zeros((48, 64, 3), np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i:03d}.png"), depth)
    ds = FolderDataset(FolderConfig(path=str(root)))
    cam, dcam = ds.rig.camera, ds.depth_camera
    assert (cam.width, cam.height, cam.fx, cam.cx) == (64, 48, 50, 31.7)
    assert (dcam.width, dcam.height, dcam.fx, dcam.fy, dcam.cx, dcam.cy) == (40, 30, 40, 41, 19.3, 14.2)
    got = next(iter(ds)).gt_depth
    assert got.shape == (48, 64)
    v, u = np.mgrid[0:48, 0:64]
    ud = np.floor((u - 31.7) * 40 / 50 + 19.3 + 0.5).astype(int)
    vd = np.floor((v - 23.9) * 41 / 52 + 14.2 + 0.5).astype(int)
    inside = (ud >= 0) & (ud < 40) & (vd >= 0) & (vd < 30)
    expected = np.where(inside, (1000 + 10 * ud + vd) / 1000, 0)
    np.testing.assert_allclose(got, expected, atol=1e-6)
    assert 0.5 < inside.mean() < 1
    # without K_depth.txt the depth maps must be on the colour grid
    (root / "K_depth.txt").unlink()
    with pytest.raises(DataError, match=r"depth map is 40x30 but the calibration says 64x48"):
        list(FolderDataset(FolderConfig(path=str(root))))
