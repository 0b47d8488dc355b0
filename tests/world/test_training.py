import json

import cv2
import numpy as np
import pytest

from smapkit.world import training
from smapkit.world.training import MARKER, TrainingConfig, write_training_set

CFG = TrainingConfig(scenes=2, frames_per_scene=4, seed=3, width=64, height=48, fps=5.0)


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    write_training_set(root, CFG, workers=1)
    return root


def test_scannet_layout(out):
    scenes = sorted(p.name for p in out.iterdir())
    assert scenes == ["scene_0000", "scene_0001"]
    for name in scenes:
        s = out / name
        for sub, ext in (("color", "jpg"), ("depth", "png"), ("pose", "txt")):
            assert sorted(p.name for p in (s / sub).iterdir()) == [f"{n}.{ext}" for n in range(4)]
        K = np.loadtxt(s / "intrinsic" / "intrinsic_color.txt")
        assert K.shape == (4, 4) and K[0, 0] == pytest.approx(0.6099 * 64, rel=1e-4)
        np.testing.assert_allclose(np.loadtxt(s / "intrinsic" / "intrinsic_depth.txt"), K)
        color = cv2.imread(str(s / "color" / "0.jpg"))
        assert color.shape == (48, 64, 3)
        depth = cv2.imread(str(s / "depth" / "0.png"), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == (48, 64) and (depth > 0).mean() > 0.9
        pose = np.loadtxt(s / "pose" / "0.txt")
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)
        assert json.loads((s / MARKER).read_text())["frames"] == 4
    a = np.loadtxt(out / "scene_0000" / "pose" / "0.txt")
    b = np.loadtxt(out / "scene_0001" / "pose" / "0.txt")
    assert np.abs(a - b).max() > 1e-3                                # scenes differ


def test_poses_are_camera_to_world(out):
    """Depth of frame 0 back-projected with its pose lands on frame 1's depth."""
    s = out / "scene_0000"
    K = np.loadtxt(s / "intrinsic" / "intrinsic_color.txt")[:3, :3]
    d0 = cv2.imread(str(s / "depth" / "0.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    d1 = cv2.imread(str(s / "depth" / "1.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    w0, w1 = np.loadtxt(s / "pose" / "0.txt"), np.loadtxt(s / "pose" / "1.txt")
    v, u = np.nonzero(d0 > 0)
    z = d0[v, u]
    p0 = np.linalg.inv(K) @ np.stack([u * z, v * z, z])
    p1 = (np.linalg.inv(w1) @ w0 @ np.vstack([p0, np.ones_like(z)]))[:3]
    uv = (K @ p1)[:2] / p1[2]
    ui, vi = np.round(uv).astype(int)
    ok = (p1[2] > 0.1) & (ui >= 0) & (ui < 64) & (vi >= 0) & (vi < 48)
    ok[ok] &= d1[vi[ok], ui[ok]] > 0
    assert ok.mean() > 0.5
    err = np.abs(d1[vi[ok], ui[ok]] - p1[2, ok])
    assert np.median(err) < 0.03


def test_rerun_skips_finished_scenes(out, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("re-rendered a finished scene")
    monkeypatch.setattr(training, "_scene_job", boom)
    write_training_set(out, CFG, workers=1)


def test_cli_with_workers(tmp_path):
    rc = training.main(["--out", str(tmp_path), "--scenes", "2", "--frames-per-scene", "2",
                        "--seed", "1", "--workers", "2", "--width", "48", "--height", "32",
                        "--format", "png"])
    assert rc == 0
    for s in ("scene_0000", "scene_0001"):
        assert (tmp_path / s / MARKER).is_file()
        assert sorted(p.name for p in (tmp_path / s / "color").iterdir()) == ["0.png", "1.png"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
