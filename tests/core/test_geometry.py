import numpy as np
import pytest
import torch

from smapkit.core.geometry import (backproject, backproject_torch, invert_pose, make_pose, nearest_rotation,
                              orthonormality_error, pose_distance, project, project_torch, quat_to_rotation,
                              raycast_depth, rotation_to_quat, so3_exp, sparse_depth_map, transform_points)
from smapkit.core.types import Observations, PinholeCamera

CAM = PinholeCamera(64, 48, 30.0, 32.0, 31.5, 23.5)


def _random_pose(rng):
    return make_pose(so3_exp(rng.normal(size=3)), rng.normal(size=3))


def test_inverse_and_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = _random_pose(rng)
        np.testing.assert_allclose(T @ invert_pose(T), np.eye(4), atol=1e-12)
        q = rotation_to_quat(T[:3, :3])
        assert q[3] >= 0
        np.testing.assert_allclose(quat_to_rotation(q), T[:3, :3], atol=1e-12)


def test_pose_distance_terms():
    T = make_pose(so3_exp([0, 0, np.pi / 2]), [0.3, 0.4, 0])
    combined, t, r = pose_distance(T)
    assert t == pytest.approx(0.5)
    assert r == pytest.approx(np.sqrt(2 * (1 - 1 / 3)))  # trace = 1 for a 90 degree turn
    assert combined == pytest.approx(np.hypot(t, r))


def test_project_inverts_backproject():
    depth = np.random.default_rng(1).uniform(0.5, 4, (48, 64)).astype(np.float32)
    uv, z = project(backproject(depth, CAM), CAM)
    v, u = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv[:, 0], u.ravel(), atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], v.ravel(), atol=1e-9)
    np.testing.assert_allclose(z, depth.ravel(), rtol=1e-6)


def test_torch_helpers_match_numpy():
    depth = np.random.default_rng(2).uniform(0.5, 4, (48, 64)).astype(np.float64)
    K = np.eye(4)
    K[:3, :3] = CAM.K
    pts = backproject_torch(torch.from_numpy(depth)[None, None], torch.from_numpy(np.linalg.inv(K))[None])
    np.testing.assert_allclose(pts[0, :3].T.numpy(), backproject(depth, CAM), atol=1e-9)
    uv, z = project_torch(pts, torch.from_numpy(K)[None])
    np.testing.assert_allclose(z[0, 0].numpy(), depth.ravel(), atol=1e-9)


def test_sparse_depth_filters_and_keeps_the_nearest():
    obs = Observations(uv=np.array([[10, 10], [10.2, 9.9], [20, 20], [30, 30], [40, 40], [-5, 3]], np.float32),
                       depth=np.array([3.0, 2.0, 6.0, 1.0, 1.5, 1.0], np.float32),
                       reproj_error=np.array([0.5, 0.5, 0.5, 3.0, 1.0, 0.1], np.float32),
                       landmark_ids=np.arange(6))
    d = sparse_depth_map(obs, CAM, max_depth=5.0, max_reproj_error=2.0)
    assert d[10, 10] == 2.0           # z-buffer: nearest of the two on one pixel
    assert d[20, 20] == 0             # deeper than 5 m
    assert d[30, 30] == 0             # reprojection error above 2 px
    assert d[40, 40] == 1.5
    assert (d > 0).sum() == 2         # the out-of-image point is dropped


def test_raycast_depth_follows_the_pixel_centre_convention():
    from smapkit.core.o3d import open3d
    o3d = open3d()
    # the plane z = 2 + 0.5 x seen from the origin: z(u) = 2 / (1 - 0.5 (u - cx) / fx)
    quad = np.array([[-10, -10, -3], [10, -10, 7], [10, 10, 7], [-10, 10, -3]], np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(quad), o3d.core.Tensor(np.array([[0, 1, 2], [0, 2, 3]], np.uint32)))
    pose = make_pose(np.eye(3), [0.0, 0.0, 0.0])
    depth = raycast_depth(scene, CAM, pose)
    u = np.arange(CAM.width)
    expected = 2.0 / (1.0 - 0.5 * (u - CAM.cx) / CAM.fx)
    np.testing.assert_allclose(depth[7], expected, rtol=1e-5)
    # moved camera: same surface, seen from 1 m back along z
    back = raycast_depth(scene, CAM, make_pose(np.eye(3), [0, 0, -1.0]))
    pts = transform_points(make_pose(np.eye(3), [0, 0, -1.0]), backproject(back, CAM))
    np.testing.assert_allclose(pts[:, 2], 2 + 0.5 * pts[:, 0], atol=1e-4)


def test_rotation_angle_of_batched_rotations():
    from smapkit.core.geometry import rotation_angle_deg, so3_exp

    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    degrees = np.array([0.0, 1e-4, 3.9, 90.0, 179.9])
    R = np.stack([so3_exp(np.deg2rad(d) * axis) for d in degrees])
    np.testing.assert_allclose(rotation_angle_deg(R), degrees, atol=1e-6)
    assert rotation_angle_deg(R[3]).shape == ()


def test_nearest_rotation_projects_onto_rotations():
    rng = np.random.default_rng(3)
    R = np.stack([so3_exp(rng.normal(size=3)) for _ in range(5)])
    S = rng.normal(scale=2e-4, size=(5, 3, 3))
    S = 0.5 * (S + np.swapaxes(S, 1, 2))                         # symmetric: R (I + S) is R's polar form
    M = R @ (np.eye(3) + S)
    assert (orthonormality_error(M) > 1e-4).all() and orthonormality_error(R).max() < 1e-12
    fixed = nearest_rotation(M)
    np.testing.assert_allclose(fixed, R, atol=1e-12)
    assert orthonormality_error(fixed).max() < 1e-12 and np.allclose(np.linalg.det(fixed), 1.0)
    # any matrix maps to a proper rotation (det +1), even a reflection
    Q = nearest_rotation(np.diag([1.0, 1.0, -1.0]) + rng.normal(scale=0.01, size=(3, 3)))
    assert orthonormality_error(Q) < 1e-12 and np.linalg.det(Q) == pytest.approx(1.0)


def test_corrections_are_interpolated_in_time_and_held_past_the_ends():
    from smapkit.core.geometry import interpolate_corrections, make_pose, rotation_angle_deg, so3_exp

    anchors = np.array([0, 100], np.int64)
    corrections = np.stack([np.eye(4), make_pose(so3_exp([0.0, 0.0, np.deg2rad(10.0)]), [0.2, 0.0, 0.0])])
    out = interpolate_corrections(np.array([-50, 0, 25, 100, 180]), anchors, corrections)
    np.testing.assert_allclose(out[[0, 1]], np.stack([np.eye(4)] * 2), atol=1e-12)
    np.testing.assert_allclose(out[[3, 4]], np.stack([corrections[1]] * 2), atol=1e-12)
    assert out[2, 0, 3] == pytest.approx(0.05) and rotation_angle_deg(out[2, :3, :3]) == pytest.approx(2.5)


def test_corrections_between_many_anchors_are_slerped_like_scipys_slerp():
    from scipy.spatial.transform import Rotation, Slerp

    from smapkit.core.geometry import interpolate_corrections, make_pose, so3_exp

    rng = np.random.default_rng(5)
    anchors = np.array([0, 40, 100, 170, 200], np.int64)
    corrections = np.stack([make_pose(so3_exp(rng.normal(scale=0.3, size=3)), rng.normal(size=3)) for _ in anchors])
    queries = np.array([-10, 0, 13, 40, 77, 99, 150, 200, 260], np.int64)
    out = interpolate_corrections(queries, anchors, corrections)
    for q, T in zip(queries, out):
        j = int(np.clip(np.searchsorted(anchors, q, side="right"), 1, len(anchors) - 1))
        w = float(np.clip((q - anchors[j - 1]) / (anchors[j] - anchors[j - 1]), 0.0, 1.0))
        pair = Rotation.from_matrix(corrections[[j - 1, j], :3, :3])
        np.testing.assert_allclose(T[:3, :3], Slerp([0.0, 1.0], pair)([w]).as_matrix()[0], atol=1e-12)
        np.testing.assert_allclose(T[:3, 3], (1 - w) * corrections[j - 1, :3, 3] + w * corrections[j, :3, 3], atol=1e-12)
    assert interpolate_corrections(np.zeros(0, np.int64), anchors, corrections).shape == (0, 4, 4)
