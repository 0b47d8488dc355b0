"""Camera geometry: SE3 helpers, projection, back-projection, sparse depth, raycasting.

NumPy functions work on float64 poses; the ``*_torch`` variants take batched tensors and
keep the inputs' device and dtype.
"""
from __future__ import annotations

import numpy as np
import torch

from smapkit.core.types import Mesh, Observations, PinholeCamera


def invert_pose(a_T_b: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform (or a stack (..., 4, 4))."""
    a_T_b = np.asarray(a_T_b, dtype=np.float64)
    R = a_T_b[..., :3, :3]
    t = a_T_b[..., :3, 3:]
    out = np.zeros_like(a_T_b)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def quat_to_rotation(q_xyzw: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions ``x y z w`` (any norm) -> (..., 3, 3) rotations."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def orthonormality_error(M: np.ndarray) -> np.ndarray:
    """``max |MᵀM - I|`` of 3x3 matrices ``M`` (..., 3, 3): 0 for a rotation (or a reflection)."""
    M = np.asarray(M, dtype=np.float64)
    return np.abs(np.swapaxes(M, -1, -2) @ M - np.eye(3)).max(axis=(-2, -1))


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation nearest ``M`` (..., 3, 3) in the Frobenius norm: ``U diag(1, 1, d) Vᵀ`` from
    the SVD ``M = U S Vᵀ``, ``d = det(U Vᵀ)`` (so det +1). ``R (I + S)`` with ``S`` small and
    symmetric gives back ``R`` exactly."""
    M = np.asarray(M, dtype=np.float64)
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= np.where(d == 0, 1.0, d)[..., None]
    return U @ Vt


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions ``x y z w`` with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        tr = np.trace(m)
        if tr > 0:
            s = np.sqrt(tr + 1.0) * 2
            out[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            out[i] = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif m[1, 1] > m[2, 2]:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            out[i] = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            out[i] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 3] < 0] *= -1
    return out.reshape(R.shape[:-2] + (4,))


def perturb_pose(pose: np.ndarray, rng: np.random.Generator, sigma_t: float, sigma_deg: float) -> np.ndarray:
    """``pose @ [Exp(r) | dt]``, r ~ N(0, sigma_deg) degrees and dt ~ N(0, sigma_t) metres per axis
    (a tracker's pose error; draws the rotation first). pose: (4, 4)."""
    rot = np.deg2rad(rng.normal(0.0, sigma_deg, 3))
    return pose @ make_pose(so3_exp(rot), rng.normal(0.0, sigma_t, 3))


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) -> 3x3 rotation."""
    omega = np.asarray(omega, dtype=np.float64)
    theta = np.linalg.norm(omega)
    Wx = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    if theta < 1e-12:
        return np.eye(3) + Wx
    return np.eye(3) + np.sin(theta) / theta * Wx + (1 - np.cos(theta)) / theta**2 * (Wx @ Wx)


def interpolate_corrections(query_ns: np.ndarray, anchor_ns: np.ndarray, corrections_n44: np.ndarray) -> np.ndarray:
    """(Q, 4, 4) pose corrections at ``query_ns`` from corrections at sorted ``anchor_ns`` (N >= 2):
    translation linear and rotation slerped between the two anchors around each query, by time;
    a query outside ``[anchor_ns[0], anchor_ns[-1]]`` takes the nearer end's correction."""
    from scipy.spatial.transform import Rotation

    query_ns, anchor_ns = np.asarray(query_ns, np.int64), np.asarray(anchor_ns, np.int64)
    hi = np.clip(np.searchsorted(anchor_ns, query_ns, side="right"), 1, len(anchor_ns) - 1)
    lo = hi - 1
    w = np.clip((query_ns - anchor_ns[lo]) / np.maximum(anchor_ns[hi] - anchor_ns[lo], 1).astype(np.float64), 0.0, 1.0)
    corrections_n44 = np.asarray(corrections_n44, np.float64)
    out = np.tile(np.eye(4), (len(query_ns), 1, 1))
    if len(query_ns) == 0:
        return out
    start, end = Rotation.from_matrix(corrections_n44[lo, :3, :3]), Rotation.from_matrix(corrections_n44[hi, :3, :3])
    # slerp: start * exp(w log(start^-1 end)), all queries at once
    out[:, :3, :3] = (start * Rotation.from_rotvec((start.inv() * end).as_rotvec() * w[:, None])).as_matrix()
    out[:, :3, 3] = (1 - w)[:, None] * corrections_n44[lo, :3, 3] + w[:, None] * corrections_n44[hi, :3, 3]
    return out


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle (deg) of rotation matrices ``R`` (..., 3, 3), from the trace and the skew part
    (``arctan2``: accurate near 0 and 180 deg)."""
    R = np.asarray(R, np.float64)
    sin = 0.5 * np.linalg.norm(np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                                         R[..., 1, 0] - R[..., 0, 1]], axis=-1), axis=-1)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arctan2(sin, cos))


def pose_distance(ref_T_src: np.ndarray) -> tuple[float, float, float]:
    """DeepVideoMVS pose distance of a relative pose: ``(combined, t_term, R_term)`` with
    ``R_term = sqrt(2 (1 - min(3, tr R) / 3))`` and ``combined = sqrt(t^2 + R^2)``."""
    t = float(np.linalg.norm(ref_T_src[:3, 3]))
    r = float(np.sqrt(max(0.0, 2.0 * (1.0 - min(3.0, float(np.trace(ref_T_src[:3, :3]))) / 3.0))))
    return float(np.sqrt(t * t + r * r)), t, r


def project(points_cam: np.ndarray, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points in the camera frame -> (uv (N, 2) pixels, depth (N,))."""
    z = points_cam[:, 2]
    safe = np.where(np.abs(z) < 1e-12, 1e-12, z)
    uv = np.stack([camera.fx * points_cam[:, 0] / safe + camera.cx,
                   camera.fy * points_cam[:, 1] / safe + camera.cy], axis=1)
    return uv, z


def backproject(depth: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """HxW depth -> (H*W, 3) points in the camera frame (rows of invalid pixels are z=0)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = depth.astype(np.float64).ravel()
    x = (u.ravel() - camera.cx) / camera.fx * z
    y = (v.ravel() - camera.cy) / camera.fy * z
    return np.stack([x, y, z], axis=1)


def transform_points(a_T_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    return points_b @ a_T_b[:3, :3].T + a_T_b[:3, 3]


def backproject_torch(depth_b1hw: torch.Tensor, invK_b44: torch.Tensor) -> torch.Tensor:
    """Depth (B, 1, H, W) and inverse intrinsics (B, 4, 4) -> homogeneous points (B, 4, H*W)."""
    b, _, h, w = depth_b1hw.shape
    dev, dt = depth_b1hw.device, depth_b1hw.dtype
    v, u = torch.meshgrid(torch.arange(h, device=dev, dtype=dt), torch.arange(w, device=dev, dtype=dt),
                          indexing="ij")
    pix = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, device=dev, dtype=dt)])
    rays = invK_b44[:, :3, :3] @ pix.unsqueeze(0)
    pts = rays * depth_b1hw.reshape(b, 1, -1)
    return torch.cat([pts, torch.ones_like(pts[:, :1])], dim=1)


def project_torch(points_b4n: torch.Tensor, K_b44: torch.Tensor,
                  eps: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """Homogeneous camera points (B, 4, N) -> (uv (B, 2, N), depth (B, 1, N))."""
    cam = K_b44[:, :3, :3] @ points_b4n[:, :3]
    z = cam[:, 2:3]
    uv = cam[:, :2] / z.clamp(min=eps)
    return uv, z


def sparse_depth_map(observations: Observations, camera: PinholeCamera, max_depth: float = 5.0,
                     max_reproj_error: float = 2.0, min_depth: float = 1e-3) -> np.ndarray:
    """Rasterise landmark observations into an HxW float32 sparse depth map.

    Keeps depth in ``(min_depth, max_depth]`` and reprojection error ``<= max_reproj_error``;
    where several land on one pixel the nearest wins (z-buffer).
    """
    depth = np.zeros((camera.height, camera.width), np.float32)
    if len(observations) == 0:
        return depth
    u = np.round(observations.uv[:, 0]).astype(np.int64)
    v = np.round(observations.uv[:, 1]).astype(np.int64)
    d = observations.depth.astype(np.float32)
    keep = ((d > min_depth) & (d <= max_depth) & (observations.reproj_error <= max_reproj_error)
            & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height))
    u, v, d = u[keep], v[keep], d[keep]
    order = np.argsort(-d)  # far first, so the nearest is written last
    depth[v[order], u[order]] = d[order]
    return depth


def resize_sparse_depth(sparse: np.ndarray, height: int, width: int) -> np.ndarray:
    """Move every valid sparse pixel to its pixel at the new size (the nearest point wins);
    nothing is interpolated. (H, W) -> (height, width) float32."""
    h, w = sparse.shape
    out = np.zeros((height, width), np.float32)
    v, u = np.nonzero(np.isfinite(sparse) & (sparse > 0))
    if u.size == 0:
        return out
    d = sparse[v, u].astype(np.float32)
    uu = np.clip(np.round((u + 0.5) * width / w - 0.5).astype(np.int64), 0, width - 1)
    vv = np.clip(np.round((v + 0.5) * height / h - 0.5).astype(np.int64), 0, height - 1)
    order = np.argsort(-d)
    out[vv[order], uu[order]] = d[order]
    return out


def render_mesh_depth(mesh: Mesh, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
    """HxW float32 z-depth of ``mesh`` seen from ``world_T_cam`` (0 where no surface)."""
    from smapkit.core.o3d import open3d

    o3d = open3d()
    depth = np.zeros((camera.height, camera.width), np.float32)
    if len(mesh.triangles) == 0:
        return depth
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, np.uint32)))
    return raycast_depth(scene, camera, world_T_cam)


def pinhole_rays(camera: PinholeCamera, world_T_cam: np.ndarray):
    """Open3D ray tensor (H, W, 6) of ``camera`` at ``world_T_cam``: origins and directions in
    the world, each direction scaled so that its camera-frame z is 1 (t_hit is z-depth)."""
    from smapkit.core.o3d import open3d

    o3d = open3d()
    # Open3D casts pixel u through (u + 0.5 - cx) / fx; smapkit's pixel centres sit at u
    K = camera.K.copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        intrinsic_matrix=o3d.core.Tensor(K), extrinsic_matrix=o3d.core.Tensor(invert_pose(world_T_cam)),
        width_px=camera.width, height_px=camera.height)


def raycast_depth(scene, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
    """HxW float32 z-depth from an Open3D ``RaycastingScene`` (0 where the ray misses)."""
    rays = pinhole_rays(camera, world_T_cam)
    t_hit = scene.cast_rays(rays)["t_hit"].numpy()
    z_cam = rays.numpy()[..., 3:] @ invert_pose(world_T_cam)[2, :3]
    depth = (t_hit * z_cam).astype(np.float32)
    depth[~np.isfinite(depth)] = 0.0
    return depth
