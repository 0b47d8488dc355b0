import numpy as np
import pytest

from smapkit.core.errors import DataError
from smapkit.core.types import Mesh
from smapkit.io.ply import read_mesh_ply, read_points_ply, write_mesh_ply


def test_mesh_ply_round_trip_readable_by_open3d(tmp_path):
    from smapkit.core.o3d import open3d

    o3d = open3d()
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.5]])
    tri = np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3]])
    col = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.25, 1.0]])
    write_mesh_ply(tmp_path / "mesh.ply", Mesh(v, tri, col))
    m = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    assert np.allclose(np.asarray(m.vertices), v) and np.array_equal(np.asarray(m.triangles), tri)
    assert np.allclose(np.asarray(m.vertex_colors), col, atol=1 / 255)
    back = read_mesh_ply(tmp_path / "mesh.ply")
    assert np.allclose(back.vertices, v) and np.array_equal(back.triangles, tri)
    assert np.allclose(back.vertex_colors, col, atol=1 / 255)
    write_mesh_ply(tmp_path / "plain.ply", Mesh(v, tri))
    plain = read_mesh_ply(tmp_path / "plain.ply")
    assert plain.vertex_colors is None and len(plain.triangles) == 3
    assert np.allclose(read_points_ply(tmp_path / "plain.ply"), v)
    data = (tmp_path / "mesh.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-7])  # a cut-off copy: Open3D alone reads garbage
    with pytest.raises(DataError, match="truncated"):
        read_mesh_ply(tmp_path / "cut.ply")
    (tmp_path / "cut.ply").write_bytes(data[:len(data) - 3 * 13 - 30])  # cut inside the vertices
    with pytest.raises(DataError, match="truncated"):
        read_points_ply(tmp_path / "cut.ply")
    (tmp_path / "bad.ply").write_text("garbage")
    with pytest.raises(DataError):
        read_mesh_ply(tmp_path / "bad.ply")
    with pytest.raises(DataError, match="not found"):
        read_mesh_ply(tmp_path / "none.ply")
