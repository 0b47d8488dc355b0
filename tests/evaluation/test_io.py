import json
import logging

import numpy as np
import pytest

from smapkit.core.errors import DataError
from smapkit.evaluation import io
from smapkit.core.geometry import make_pose, so3_exp
from smapkit.core.types import Mesh, PinholeCamera


def poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([make_pose(so3_exp(rng.normal(size=3)), rng.normal(size=3)) for _ in range(n)])


def test_tum_round_trip_keeps_nanoseconds(tmp_path):
    ts = np.array([1403715274312143104, 1403715274362142976, 1403715274412143000], np.int64)
    P = poses(3)
    path = tmp_path / "trajectory.txt"
    io.write_tum_trajectory(path, ts, P)
    first = path.read_text().splitlines()[1]
    assert first.startswith("1403715274.312143104 ")
    ts2, P2 = io.read_tum_trajectory(path)
    assert ts2.dtype == np.int64 and np.array_equal(ts2, ts)
    assert np.allclose(P2, P, atol=1e-8)
    assert np.array_equal(io.read_trajectory(path)[0], ts)
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was renamed


def test_tum_scientific_timestamps(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("1.403715529112143517e+09 0 0 0 0 0 0 1\n1.403715529212142944e+09 1 0 0 0 0 0 1\n")
    ts, P = io.read_tum_trajectory(path)
    assert ts.tolist() == [1403715529112143517, 1403715529212142944]
    assert np.allclose(P[1], make_pose(np.eye(3), [1, 0, 0]))


@pytest.mark.parametrize("text,line,words", [
    ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0\n", 2, "8 values"),
    ("1.0 0 0 0 0 0 0 1\n# c\n0.5 0 0 0 0 0 0 1\n", 3, "backwards"),
    ("1.0 0 0 nan 0 0 0 1\n", 1, "finite"),
    ("1.0 0 0 0 0 0 0 0\n", 1, "zero norm"),
    ("abc 0 0 0 0 0 0 1\n", 1, "not a number"),
])
def test_tum_errors_name_file_and_line(tmp_path, text, line, words):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(DataError, match=words) as e:
        io.read_tum_trajectory(path)
    assert e.value.line == line and e.value.path == path


def test_duplicate_timestamps_are_skipped_with_a_count(tmp_path, caplog):
    path = tmp_path / "dup.txt"
    path.write_text("1.0 0 0 0 0 0 0 1\n1.0 5 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n")
    with caplog.at_level(logging.WARNING):
        ts, P = io.read_tum_trajectory(path)
    assert len(ts) == 2 and P[0, 0, 3] == 0.0  # the first row of a timestamp is kept
    assert "skipped 1 row" in caplog.text and "line 2" in caplog.text
    with pytest.raises(DataError, match="no trajectory rows"):
        (tmp_path / "empty.txt").write_text("# nothing\n")
        io.read_tum_trajectory(tmp_path / "empty.txt")
    with pytest.raises(DataError, match="cannot read"):
        io.read_tum_trajectory(tmp_path / "missing.txt")


def test_euroc_csv(tmp_path):
    path = tmp_path / "data.csv"
    q_wxyz = np.array([0.5, 0.5, -0.5, 0.5])
    path.write_text("#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z, v_x\n"
                    f"1403715524922140000,1,2,3,{','.join(map(str, q_wxyz))},9\n"
                    "1403715524947140000.0000,1,2,3,1,0,0,0,9\n")
    ts, P = io.read_euroc_trajectory(path)
    assert ts.tolist() == [1403715524922140000, 1403715524947140000]
    from smapkit.core.geometry import quat_to_rotation
    assert np.allclose(P[0, :3, :3], quat_to_rotation(q_wxyz[[1, 2, 3, 0]]))
    assert np.allclose(P[0, :3, 3], [1, 2, 3]) and np.allclose(P[1, :3, :3], np.eye(3))
    assert np.array_equal(io.read_trajectory(path)[0], ts)  # sniffed by the commas
    path.write_text("1403715524922140000,1,2,3\n")
    with pytest.raises(DataError, match="at least 8") as e:
        io.read_euroc_trajectory(path)
    assert e.value.line == 1


def test_real_euroc_ground_truth(shared_data):
    ts, P = io.read_trajectory(shared_data / "trajectories" / "V102_groundtruth.csv")
    assert len(ts) == 16702 and ts[0] == 1403715524907143168
    assert np.allclose(P[0, :3, 3], [0.515356, 1.996773, 0.971104])
    assert np.allclose(np.linalg.det(P[:, :3, :3]), 1.0)
    ts, P = io.read_trajectory(shared_data / "euroc_v101_micro" / "V101_cam0_groundtruth.txt")
    assert len(ts) == 2871 and ts[0] == 1403715274312143104


def test_depth_png_encoding(tmp_path):
    d = np.array([[0.0, 1.2344, np.nan], [70.0, -1.0, 0.0004]], np.float32)
    raw = io.encode_depth_png(d)
    assert raw.dtype == np.uint16
    assert raw.tolist() == [[0, 1234, 0], [65535, 0, 0]]
    io.write_depth_png(tmp_path / "d.png", d)
    back = io.read_depth_png(tmp_path / "d.png")
    assert back.dtype == np.float32 and back[0, 1] == pytest.approx(1.234) and back[1, 0] == 65.535
    import cv2
    cv2.imwrite(str(tmp_path / "u8.png"), np.full((4, 4), 9, np.uint8))
    with pytest.raises(DataError, match="16-bit"):
        io.read_depth_png(tmp_path / "u8.png")
    cv2.imwrite(str(tmp_path / "metres.png"), np.full((4, 4), 3, np.uint16))
    with pytest.raises(DataError, match="metres"):
        io.read_depth_png(tmp_path / "metres.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match="cannot read"):
        io.read_depth_png(tmp_path / "junk.png")


def test_keyframes_round_trip(tmp_path):
    cam = PinholeCamera(8, 6, 10.0, 11.0, 3.5, 2.5)
    folder = tmp_path / "keyframes"
    rng = np.random.default_rng(0)
    depths = [rng.uniform(0.5, 4.0, (6, 8)).astype(np.float32) for _ in range(2)]
    depths[0][0, 0] = 0.0
    P = poses(3)
    io.write_keyframe(folder, 2_000_000_001, depths[1], P[1], cam)
    io.write_keyframe(folder, 1_000_000_000, depths[0], P[0], cam, fused_depth=depths[0] * 2)
    io.write_keyframe(folder, 2_000_000_001, depths[1], P[2], cam)  # pose refined later: last wins
    assert (folder / "depth" / "1000000000.png").is_file()
    assert (folder / "fused" / "1000000000.png").is_file()
    assert (folder / "camera.txt").read_text().split() == ["8", "6", "10.0", "11.0", "3.5", "2.5"]
    kfs = io.read_keyframes(folder)
    assert [k.timestamp_ns for k in kfs] == [1_000_000_000, 2_000_000_001]
    ts, depth, T, camera, fused = kfs[0]
    assert camera == cam and np.allclose(T, P[0], atol=1e-8)
    assert np.abs(depth - depths[0]).max() <= 0.0005 + 1e-6 and depth[0, 0] == 0.0
    assert np.abs(fused - depths[0] * 2).max() <= 0.0005 + 1e-6
    assert kfs[1].fused_depth is None and np.allclose(kfs[1].world_T_cam, P[2], atol=1e-8)
    with pytest.raises(DataError, match="differs"):
        io.write_keyframe(folder, 3, depths[0], P[0], PinholeCamera(8, 6, 12.0, 11.0, 3.5, 2.5))
    with pytest.raises(ValueError):
        io.write_keyframe(folder, 3, depths[0][:2], P[0], cam)
    (folder / "depth" / "1000000000.png").unlink()
    with pytest.raises(DataError, match="no depth map") as e:
        io.read_keyframes(folder)
    assert e.value.line == 2
    with pytest.raises(DataError, match="poses.txt"):
        io.read_keyframes(tmp_path / "nowhere")


def test_mesh_ply_round_trip_readable_by_open3d(tmp_path):
    from smapkit.core.o3d import open3d

    o3d = open3d()
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.5]])
    tri = np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3]])
    col = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.25, 1.0]])
    io.write_mesh_ply(tmp_path / "mesh.ply", Mesh(v, tri, col))
    m = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    assert np.allclose(np.asarray(m.vertices), v) and np.array_equal(np.asarray(m.triangles), tri)
    assert np.allclose(np.asarray(m.vertex_colors), col, atol=1 / 255)
    back = io.read_mesh_ply(tmp_path / "mesh.ply")
    assert np.allclose(back.vertices, v) and np.array_equal(back.triangles, tri)
    assert np.allclose(back.vertex_colors, col, atol=1 / 255)
    io.write_mesh_ply(tmp_path / "plain.ply", Mesh(v, tri))
    plain = io.read_mesh_ply(tmp_path / "plain.ply")
    assert plain.vertex_colors is None and len(plain.triangles) == 3
    assert np.allclose(io.read_points_ply(tmp_path / "plain.ply"), v)
    data = (tmp_path / "mesh.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-7])  # a cut-off copy: Open3D alone reads garbage
    with pytest.raises(DataError, match="truncated"):
        io.read_mesh_ply(tmp_path / "cut.ply")
    (tmp_path / "cut.ply").write_bytes(data[:len(data) - 3 * 13 - 30])  # cut inside the vertices
    with pytest.raises(DataError, match="truncated"):
        io.read_points_ply(tmp_path / "cut.ply")
    (tmp_path / "bad.ply").write_text("garbage")
    with pytest.raises(DataError):
        io.read_mesh_ply(tmp_path / "bad.ply")
    with pytest.raises(DataError, match="not found"):
        io.read_mesh_ply(tmp_path / "none.ply")


def test_metrics_json_atomic_and_strict(tmp_path):
    path = tmp_path / "metrics.json"
    io.write_metrics_json(path, {"depth": {"abs_rel": np.float32(0.5), "n": np.int64(3),
                                           "bad": float("nan")}, "frames": 4})
    data = json.loads(path.read_text())
    assert data == {"depth": {"abs_rel": 0.5, "n": 3, "bad": None}, "frames": 4}
    assert io.read_metrics_json(path) == data
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]
