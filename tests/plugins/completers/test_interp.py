"""completer=interp and completer=none on sparse samples of ray-cast planes."""
from __future__ import annotations

import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import make_pose, raycast_depth, so3_exp
from smapkit.core.types import PinholeCamera
from smapkit_plugins.completers.interp import (NONE_SPEC, SPEC, InterpolationCompleter,
                                              InterpolationCompleterConfig, NoCompleter,
                                              interpolate_depth)

CAMERA = PinholeCamera(160, 120, 120.0, 120.0, 79.5, 59.5)


def tilted_plane_depth() -> np.ndarray:
    """Ray-cast z-depth of a large tilted plane 2-4 m in front of the camera."""
    from smapkit.core.o3d import open3d

    o3d = open3d()
    plane = o3d.geometry.TriangleMesh.create_box(20.0, 20.0, 0.01)
    plane.translate((-10.0, -10.0, 0.0))
    plane.transform(make_pose(so3_exp([0.5, 0.3, 0.0]), [0.0, 0.0, 3.0]))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(plane))
    return raycast_depth(scene, CAMERA, np.eye(4))


def sample(depth: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    sparse = np.zeros_like(depth)
    idx = rng.choice(depth.size, n, replace=False)
    sparse.flat[idx] = depth.flat[idx]
    return sparse


def hull_mask(sparse: np.ndarray) -> np.ndarray:
    from scipy.spatial import Delaunay

    v, u = np.nonzero(sparse)
    gv, gu = np.mgrid[0:sparse.shape[0], 0:sparse.shape[1]]
    inside = Delaunay(np.stack([u, v], 1)).find_simplex(np.stack([gu.ravel(), gv.ravel()], 1)) >= 0
    return inside.reshape(sparse.shape)


def test_specs():
    assert SPEC.name == "interp" and SPEC.target is InterpolationCompleter
    assert NONE_SPEC.name == "none" and NONE_SPEC.target is NoCompleter


def test_a_plane_is_reproduced_exactly_inside_the_hull():
    depth = tilted_plane_depth()
    assert (depth > 0).all() and depth.max() - depth.min() > 0.5  # really tilted
    sparse = sample(depth, 250)
    prior = InterpolationCompleter(InterpolationCompleterConfig(outside="zero")).complete(
        np.zeros((120, 160, 3), np.uint8), sparse, CAMERA)
    assert prior.depth.dtype == np.float32 and prior.decoder_features is None
    inside = hull_mask(sparse)
    assert ((prior.depth > 0) == inside).all()
    assert np.abs(prior.depth - depth)[inside].max() < 1e-4


def test_nearest_fill_outside_the_hull():
    depth = tilted_plane_depth()
    sparse = sample(depth, 40, seed=1)
    dense = InterpolationCompleter().complete(np.zeros((120, 160), np.uint8), sparse, CAMERA).depth
    assert (dense > 0).all()
    assert set(np.unique(dense[~hull_mask(sparse)])) <= set(sparse[sparse > 0])
    assert dense[sparse > 0] == pytest.approx(sparse[sparse > 0])


def test_step_edges_stay_within_the_sample_range():
    sparse = np.zeros((60, 80), np.float32)
    rng = np.random.default_rng(2)
    sparse.flat[rng.choice(sparse.size, 120, replace=False)] = 1.0
    sparse[:, 40:][sparse[:, 40:] > 0] = 4.0
    dense = interpolate_depth(sparse)
    assert dense.min() >= 1.0 - 1e-6 and dense.max() <= 4.0 + 1e-6


def test_degenerate_inputs():
    empty = np.zeros((30, 40), np.float32)
    assert (interpolate_depth(empty) == 0).all()
    one = empty.copy()
    one[5, 5] = 2.5
    assert np.allclose(interpolate_depth(one), 2.5)
    assert (interpolate_depth(one, "zero") == 0).all()
    collinear = empty.copy()
    collinear[10, 5:30:5] = [1.0, 2.0, 3.0, 4.0, 5.0]
    dense = interpolate_depth(collinear)
    assert np.isfinite(dense).all() and dense[10, 15] == pytest.approx(3.0)
    bad = empty.copy()
    bad[0, 0], bad[1, 1], bad[2, 2] = np.nan, -1.0, np.inf
    assert (interpolate_depth(bad) == 0).all()


def test_none_completer_is_all_zero():
    sparse = sample(tilted_plane_depth(), 50)
    prior = NoCompleter().complete(np.zeros((120, 160), np.uint8), sparse, CAMERA)
    assert prior.depth.shape == sparse.shape and prior.depth.dtype == np.float32
    assert not prior.depth.any()


def test_bad_outside_option():
    with pytest.raises(SmapkitError, match="outside"):
        InterpolationCompleter(InterpolationCompleterConfig(outside="linear"))
