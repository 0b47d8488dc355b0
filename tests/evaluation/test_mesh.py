import numpy as np
import pytest

from smapkit.evaluation.mesh import (align_points, cull_to_frustums, evaluate_mesh, mesh_metrics,
                                     sample_mesh_points)
from smapkit.core.geometry import make_pose
from smapkit.core.types import Mesh, PinholeCamera


def plane_grid(n, h, z=0.0, nx=None):
    i, j = np.meshgrid(np.arange(nx or n), np.arange(n), indexing="ij")
    return np.stack([i.ravel() * h, j.ravel() * h, np.full(i.size, z)], axis=1)


@pytest.mark.parametrize("d,inside", [(0.03, True), (0.08, False)])
def test_parallel_planes_closed_form(d, inside):
    gt = plane_grid(51, 0.02)
    pred = plane_grid(51, 0.02, z=d)
    m = mesh_metrics(pred, gt, threshold=0.05)
    assert m["accuracy_m"] == pytest.approx(d, abs=1e-12)
    assert m["completeness_m"] == pytest.approx(d, abs=1e-12)
    assert m["chamfer_m"] == pytest.approx(d, abs=1e-12)
    expected = 1.0 if inside else 0.0
    assert m["precision"] == m["recall"] == m["fscore"] == expected
    assert m["threshold_m"] == 0.05


def test_pred_mask_applies_to_accuracy_and_precision_only():
    gt = plane_grid(51, 0.02)                 # x in [0, 1]
    pred = plane_grid(51, 0.02, z=0.03, nx=101)  # x in [0, 2]: half of it outside the GT
    inside = pred[:, 0] <= 1.0 + 1e-9
    m = mesh_metrics(pred, gt, pred_mask=inside)
    assert m["accuracy_m"] == pytest.approx(0.03, abs=1e-12) and m["precision"] == 1.0
    assert m["completeness_m"] == pytest.approx(0.03, abs=1e-12) and m["recall"] == 1.0
    unmasked = mesh_metrics(pred, gt)
    assert unmasked["accuracy_m"] > 0.2 and unmasked["precision"] < 0.55
    # distances are capped at max_dist: points 1 m away count 1 m at most
    far = mesh_metrics(gt + [0, 0, 5.0], gt, max_dist=1.0)
    assert far["accuracy_m"] == 1.0 and far["fscore"] == 0.0
    with pytest.raises(ValueError):
        mesh_metrics(pred, gt, pred_mask=inside[:10])


def cube_surface_grid(h):
    """Grid points of spacing h on the surface of the unit cube [0, 1]^3."""
    n = int(round(1 / h)) + 1
    g = np.arange(n) * h
    a, b = np.meshgrid(g, g, indexing="ij")
    a, b = a.ravel(), b.ravel()
    faces = []
    for axis in range(3):
        for value in (0.0, 1.0):
            p = np.empty((a.size, 3))
            others = [k for k in range(3) if k != axis]
            p[:, axis], p[:, others[0]], p[:, others[1]] = value, a, b
            faces.append(p)
    return np.unique(np.round(np.concatenate(faces) / h).astype(np.int64), axis=0) * h


def distance_to_unit_cube_surface(p):
    """Exact distance from points to the surface of [0, 1]^3."""
    inside = np.all((p >= 0) & (p <= 1), axis=1)
    d_in = np.min(np.concatenate([p, 1 - p], axis=1), axis=1)
    d_out = np.linalg.norm(p - np.clip(p, 0, 1), axis=1)
    return np.where(inside, d_in, d_out)


def shifted_cube_closed_form(d, tau):
    """Unit cube vs the same cube shifted by d (< 0.5) along x, continuous surfaces.

    Pred faces: x = 1 + d lies d from the GT face x = 1; x = d lies inside the GT cube, at
    distance min(d, m) with m = distance to the border of the unit square (P(m > r) =
    (1 - 2r)^2), mean = integral_0^d (1 - 2r)^2 dr = (1 - (1 - 2d)^3) / 6; the four side
    faces are on the GT faces for x <= 1 and (x - 1) away beyond, mean d^2 / 2.
    """
    acc = ((1 - (1 - 2 * d) ** 3) / 6 + d + 4 * d * d / 2) / 6
    inner = 1.0 if tau > d else 1 - (1 - 2 * tau) ** 2
    prec = (inner + (1.0 if d < tau else 0.0) + 4 * (1 - d + min(tau, d))) / 6
    return acc, prec


def test_shifted_cube_matches_closed_form():
    h, d, tau = 0.01, 0.1, 0.05
    gt = cube_surface_grid(h)
    pred = gt + [d, 0, 0]
    m = mesh_metrics(pred, gt, threshold=tau)
    # exact for the grid: every nearest GT surface point is itself a grid point
    ref = distance_to_unit_cube_surface(pred)
    assert m["accuracy_m"] == pytest.approx(ref.mean(), abs=1e-12)
    assert m["precision"] == pytest.approx(np.mean(ref < tau), abs=1e-12)
    # the shift is symmetric: completeness equals accuracy
    assert m["completeness_m"] == pytest.approx(m["accuracy_m"], abs=1e-12)
    assert m["recall"] == pytest.approx(m["precision"], abs=1e-12)
    acc, prec = shifted_cube_closed_form(d, tau)
    assert acc == pytest.approx(0.0335556, abs=1e-6) and prec == pytest.approx(0.665)
    assert m["accuracy_m"] == pytest.approx(acc, abs=1e-3)   # grid vs continuous: O(h)
    assert m["precision"] == pytest.approx(prec, abs=0.02)
    assert m["fscore"] == pytest.approx(m["precision"], abs=1e-12)


def unit_cube_mesh():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tri = [t for a, b, c, e in quads for t in ((a, b, c), (a, c, e))]
    return Mesh(v, np.array(tri))


def test_sampling_is_on_the_surface_and_area_weighted():
    pts = sample_mesh_points(unit_cube_mesh(), 60_000, rng=0)
    assert pts.shape == (60_000, 3)
    assert np.allclose(distance_to_unit_cube_surface(pts), 0.0, atol=1e-12)
    face = np.argmax(np.concatenate([pts < 1e-12, pts > 1 - 1e-12], axis=1), axis=1)
    share = np.bincount(face, minlength=6) / len(pts)
    assert np.allclose(share, 1 / 6, atol=0.01)
    # two triangles of area 0.5 and 1.5 get a quarter and three quarters of the points
    two = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [10, 0, 0], [13, 0, 0], [10, 1, 0]], float),
               np.array([[0, 1, 2], [3, 4, 5]]))
    p = sample_mesh_points(two, 40_000, rng=1)
    assert np.mean(p[:, 0] < 5) == pytest.approx(0.25, abs=0.01)
    assert np.array_equal(p, sample_mesh_points(two, 40_000, rng=1))  # deterministic
    with pytest.raises(ValueError):
        sample_mesh_points(Mesh(np.zeros((3, 3)), np.zeros((0, 3), int)), 10)


def test_evaluate_mesh_sampled_cube_vs_closed_form():
    gt = cube_surface_grid(0.005)
    m = evaluate_mesh(unit_cube_mesh(), gt, n_samples=100_000, rng=0, threshold=0.05,
                      pred_transform=make_pose(np.eye(3), [0.1, 0, 0]))
    acc, prec = shifted_cube_closed_form(0.1, 0.05)
    # random samples against a 5 mm grid: the nearest-neighbour distance adds < 2 mm
    assert acc <= m["accuracy_m"] <= acc + 0.002
    assert m["precision"] == pytest.approx(prec, abs=0.01)


def test_cull_to_frustums():
    cam = PinholeCamera(100, 80, 50.0, 50.0, 49.5, 39.5)
    pose0 = np.eye(4)                                    # at the origin, looking along +z
    pose1 = make_pose(np.diag([-1.0, 1.0, -1.0]), [0, 0, 10.0])  # at z = 10 looking along -z
    pts = np.array([[0, 0, 2.0],     # seen by camera 0
                    [0, 0, -1.0],    # behind camera 0, 11 m from camera 1: unseen
                    [5.0, 0, 2.0],   # outside camera 0's image
                    [0, 0, 6.0],     # beyond 5 m for 0, 4 m in front of camera 1: seen by 1
                    [0, 0, 5.5]])    # 5.5 and 4.5 m: seen by 1 only
    m = cull_to_frustums(pts, cam, pose0[None], max_depth=5.0)
    assert m.tolist() == [True, False, False, False, False]
    m = cull_to_frustums(pts, [cam, cam], np.stack([pose0, pose1]), max_depth=5.0)
    assert m.tolist() == [True, False, False, True, True]
    # occlusion: camera 0 sees a wall at 1 m; the point at 2 m is behind it
    wall = np.full((80, 100), 1.0, np.float32)
    assert not cull_to_frustums(pts[:1], cam, pose0[None], depth_maps=[wall])[0]
    wall[:] = 1.98  # within the 5 cm tolerance
    assert cull_to_frustums(pts[:1], cam, pose0[None], depth_maps=[wall])[0]
    # subsampling the views keeps the first and the last
    many = np.stack([pose0] * 9 + [pose1])
    assert cull_to_frustums(pts, cam, many, max_views=2).tolist() == [True, False, False, True, True]


def test_align_points_sim3():
    M = make_pose(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]), [1, 2, 3])
    M[:3, :3] *= 2.0
    out = align_points(np.array([[1.0, 0, 0]]), M)
    assert np.allclose(out, [[1, 4, 3]])
    assert np.array_equal(align_points(out, None), out)
