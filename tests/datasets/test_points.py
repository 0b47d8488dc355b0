"""Ground-truth points of a PLY: a cloud's points, or points sampled on a mesh's surface."""
from pathlib import Path

import numpy as np
import pytest

from smapkit.datasets.points import ground_truth_points
from smapkit.core.errors import DataError

SQUARE = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0]])


def _ply(path: Path, vertices: np.ndarray, faces: tuple = ()) -> Path:
    head = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}",
            "property float x", "property float y", "property float z"]
    if faces:
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    rows = [" ".join(f"{v:g}" for v in p) for p in vertices] + [f"3 {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(head + ["end_header"] + rows) + "\n")
    return path


def test_a_point_cloud_gives_its_points(tmp_path):
    np.testing.assert_allclose(ground_truth_points(_ply(tmp_path / "c.ply", SQUARE)), SQUARE)


def test_a_mesh_gives_points_sampled_on_its_surface_or_its_vertices(tmp_path):
    path = _ply(tmp_path / "m.ply", SQUARE, ((0, 1, 2), (0, 2, 3)))
    points = ground_truth_points(path, spacing_m=0.05)
    assert len(points) == 400                                     # 1 m^2 at one point per 5 cm^2
    np.testing.assert_allclose(points[:, 2], 1.0)
    assert (points[:, :2] > -1e-12).all() and (points[:, :2] < 1 + 1e-12).all()
    np.testing.assert_array_equal(points, ground_truth_points(path, spacing_m=0.05))    # deterministic
    np.testing.assert_allclose(ground_truth_points(path, sample_mesh=False), SQUARE)


def test_sampling_is_capped_and_never_below_the_vertex_count(tmp_path):
    path = _ply(tmp_path / "m.ply", SQUARE, ((0, 1, 2), (0, 2, 3)))
    assert len(ground_truth_points(path, spacing_m=0.01, max_points=1000)) == 1000
    assert len(ground_truth_points(path, spacing_m=10.0, max_points=1000)) == 4


def test_not_a_ply_is_a_data_error(tmp_path):
    (tmp_path / "x.ply").write_text("solid x\n")
    with pytest.raises(DataError, match="not a PLY"):
        ground_truth_points(tmp_path / "x.ply")
