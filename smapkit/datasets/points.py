"""Ground-truth point clouds: a PLY's points, or points sampled on a PLY mesh's surface."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from smapkit.core.errors import DataError
from smapkit.datasets.base import require_file


def read_points_ply(path: Path, sample_mesh: bool = True, spacing_m: float = 0.01,
                    max_points: int = 2_000_000) -> np.ndarray:
    """(N, 3) float64 ground-truth points of a PLY.

    A point cloud gives its points. A triangle mesh gives points sampled uniformly on its
    surface (about one per ``spacing_m``^2, deterministic) when ``sample_mesh``, else its
    vertices (ScanNet's dense meshes, as the TransformerFusion protocol uses them).
    """
    from smapkit.core.o3d import open3d

    o3d = open3d()
    require_file(path, "ground-truth PLY")
    if _ply_face_count(path) > 0:
        mesh = o3d.io.read_triangle_mesh(str(path))
        if not sample_mesh:
            return np.asarray(mesh.vertices, np.float64).copy()
        return sample_mesh_points(np.asarray(mesh.vertices), np.asarray(mesh.triangles), spacing_m,
                                  max_points)
    points = np.asarray(o3d.io.read_point_cloud(str(path)).points, np.float64)
    if len(points) == 0:
        raise DataError(path, "ground-truth PLY holds no points or triangles (or is unreadable)")
    return points


def _ply_face_count(path: Path) -> int:
    """Number of faces a PLY header declares (0 for a point cloud)."""
    with open(path, "rb") as f:
        header = f.read(4096).split(b"end_header")[0].decode("ascii", errors="replace")
    if not header.startswith("ply"):
        raise DataError(path, "not a PLY file")
    for line in header.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element" and parts[1] == "face":
            return int(parts[2])
    return 0


def sample_mesh_points(vertices: np.ndarray, triangles: np.ndarray, spacing_m: float,
                       max_points: int, seed: int = 0) -> np.ndarray:
    """Points sampled uniformly (by area) on a triangle mesh, (N, 3) float64."""
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(triangles, np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n = int(min(max_points, max(len(v), np.ceil(area.sum() / spacing_m**2))))
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.einsum("nk,nkd->nd", w, tri[pick])
