import numpy as np
import pytest

from smapkit.core.errors import DataError
from smapkit.core.geometry import make_pose, so3_exp
from smapkit.core.types import PinholeCamera
from smapkit.io.depth import encode_depth_png, read_depth_png, read_keyframes, write_depth_png, write_keyframe


def poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([make_pose(so3_exp(rng.normal(size=3)), rng.normal(size=3)) for _ in range(n)])


def test_depth_png_encoding(tmp_path):
    d = np.array([[0.0, 1.2344, np.nan], [70.0, -1.0, 0.0004]], np.float32)
    raw = encode_depth_png(d)
    assert raw.dtype == np.uint16
    assert raw.tolist() == [[0, 1234, 0], [65535, 0, 0]]
    write_depth_png(tmp_path / "d.png", d)
    back = read_depth_png(tmp_path / "d.png")
    assert back.dtype == np.float32 and back[0, 1] == pytest.approx(1.234) and back[1, 0] == 65.535
    import cv2
    cv2.imwrite(str(tmp_path / "u8.png"), np.full((4, 4), 9, np.uint8))
    with pytest.raises(DataError, match="16-bit"):
        read_depth_png(tmp_path / "u8.png")
    cv2.imwrite(str(tmp_path / "metres.png"), np.full((4, 4), 3, np.uint16))
    with pytest.raises(DataError, match="metres"):
        read_depth_png(tmp_path / "metres.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match="cannot read"):
        read_depth_png(tmp_path / "junk.png")


def test_keyframes_round_trip(tmp_path):
    cam = PinholeCamera(8, 6, 10.0, 11.0, 3.5, 2.5)
    folder = tmp_path / "keyframes"
    rng = np.random.default_rng(0)
    depths = [rng.uniform(0.5, 4.0, (6, 8)).astype(np.float32) for _ in range(2)]
    depths[0][0, 0] = 0.0
    P = poses(3)
    write_keyframe(folder, 2_000_000_001, depths[1], P[1], cam)
    write_keyframe(folder, 1_000_000_000, depths[0], P[0], cam, fused_depth=depths[0] * 2)
    write_keyframe(folder, 2_000_000_001, depths[1], P[2], cam)  # pose refined later: last wins
    assert (folder / "depth" / "1000000000.png").is_file()
    assert (folder / "fused" / "1000000000.png").is_file()
    assert (folder / "camera.txt").read_text().split() == ["8", "6", "10.0", "11.0", "3.5", "2.5"]
    kfs = read_keyframes(folder)
    assert [k.timestamp_ns for k in kfs] == [1_000_000_000, 2_000_000_001]
    ts, depth, T, camera, fused = kfs[0]
    assert camera == cam and np.allclose(T, P[0], atol=1e-8)
    assert np.abs(depth - depths[0]).max() <= 0.0005 + 1e-6 and depth[0, 0] == 0.0
    assert np.abs(fused - depths[0] * 2).max() <= 0.0005 + 1e-6
    assert kfs[1].fused_depth is None and np.allclose(kfs[1].world_T_cam, P[2], atol=1e-8)
    with pytest.raises(DataError, match="differs"):
        write_keyframe(folder, 3, depths[0], P[0], PinholeCamera(8, 6, 12.0, 11.0, 3.5, 2.5))
    with pytest.raises(ValueError):
        write_keyframe(folder, 3, depths[0][:2], P[0], cam)
    (folder / "depth" / "1000000000.png").unlink()
    with pytest.raises(DataError, match="no depth map") as e:
        read_keyframes(folder)
    assert e.value.line == 2
    with pytest.raises(DataError, match="poses.txt"):
        read_keyframes(tmp_path / "nowhere")
