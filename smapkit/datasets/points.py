"""Ground-truth point clouds of a dataset: a PLY's points, or points sampled on a PLY mesh's
surface. Reading is :mod:`smapkit.io.ply`'s, sampling :func:`smapkit.evaluation.mesh.sample_mesh_points`."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from smapkit.datasets.base import require_file


def ground_truth_points(path: Path, sample_mesh: bool = True, spacing_m: float = 0.01,
                        max_points: int = 2_000_000, seed: int = 0) -> np.ndarray:
    """(N, 3) float64 ground-truth points of a PLY.

    A point cloud gives its points. A triangle mesh gives points sampled uniformly on its
    surface (about one per ``spacing_m``^2, at least one per vertex, at most ``max_points``;
    deterministic for a ``seed``) when ``sample_mesh``, else its vertices (ScanNet's dense
    meshes, as the TransformerFusion protocol uses them). A file that is not a PLY, or holds
    less than its header declares, raises DataError naming it.
    """
    from smapkit.evaluation.mesh import sample_mesh_points, triangle_areas
    from smapkit.io.ply import read_mesh_ply

    require_file(path, "ground-truth PLY")
    mesh = read_mesh_ply(path)
    if len(mesh.triangles) == 0 or not sample_mesh:
        return mesh.vertices
    n = int(min(max_points, max(len(mesh.vertices), np.ceil(triangle_areas(mesh).sum() / spacing_m**2))))
    return sample_mesh_points(mesh, n, seed)
