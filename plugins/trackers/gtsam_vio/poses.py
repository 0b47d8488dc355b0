"""Small pose and calibration helpers of the GTSAM trackers."""
from __future__ import annotations

import numpy as np

from smapkit.core.types import SensorRig

def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def rigid(pose: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``pose`` re-orthonormalised, or ``fallback`` when it is not finite."""
    pose = np.asarray(pose, np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        return np.array(fallback, np.float64)
    U, _, Vt = np.linalg.svd(pose[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        return np.array(fallback, np.float64)
    return make_T(R, pose[:3, 3])


def yaw_anchor(world_T_body: np.ndarray, anchor: np.ndarray, full: bool = False) -> np.ndarray:
    """``world_T_body`` moved to ``anchor``'s position and rotated about the world z axis to
    its heading (``full``: the whole anchor pose)."""
    if full:
        return np.array(anchor, np.float64)
    def heading(R):
        x = R[:, 0] if abs(R[2, 0]) < 0.9 else R[:, 1]
        return np.arctan2(x[1], x[0])
    dyaw = heading(anchor[:3, :3]) - heading(world_T_body[:3, :3])
    c, s = np.cos(dyaw), np.sin(dyaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return make_T(Rz @ world_T_body[:3, :3], anchor[:3, 3])


def calibration_problem(rig: SensorRig, inertial: bool) -> str | None:
    """A one-line description of an unusable calibration, or None."""
    cam = rig.camera
    vals = np.array([cam.fx, cam.fy, cam.cx, cam.cy], np.float64)
    if not np.isfinite(vals).all() or cam.fx <= 0 or cam.fy <= 0:
        return f"camera intrinsics are unusable (fx={cam.fx}, fy={cam.fy}, cx={cam.cx}, cy={cam.cy})"
    if cam.width <= 0 or cam.height <= 0:
        return f"camera size {cam.width}x{cam.height} is not positive"
    T = np.asarray(rig.imu_T_cam, np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all() or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-3):
        return "imu_T_cam is not a rigid transform"
    if inertial and rig.imu_noise is not None:
        n = rig.imu_noise
        dens = np.array([n.gyro_noise_density, n.gyro_random_walk, n.accel_noise_density, n.accel_random_walk])
        if not np.isfinite(dens).all() or (dens <= 0).any():
            return "IMU noise densities must be positive"
        g = np.asarray(rig.gravity_world, np.float64)
        if not np.isfinite(g).all() or not 1.0 < np.linalg.norm(g) < 20.0:
            return "gravity_world is implausible"
    return None


def similarity_from_poses(src: np.ndarray, dst: np.ndarray):
    """The similarity taking camera poses ``src`` (N, 4, 4) onto ``dst`` (N, 4, 4), N >= 2:
    rotation ``R`` from the mean of ``dst_R src_R^T`` (well determined even when the
    positions lie on a line), then scale ``s`` and translation ``t`` by least squares on the
    positions, ``dst_c ~ s R src_c + t``. Returns ``(R, t, s, residual)``, ``residual`` the RMS
    position error over the RMS spread of the ``dst`` positions; None when ``s`` is not
    positive or the positions do not spread."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    U, _, Vt = np.linalg.svd(np.einsum("nij,nkj->ik", dst[:, :3, :3], src[:, :3, :3]))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    a, b = src[:, :3, 3], dst[:, :3, 3]
    xa, xb = (a - a.mean(0)) @ R.T, b - b.mean(0)
    spread = float(np.sqrt((xb * xb).sum(1).mean()))
    if float((xa * xa).sum()) < 1e-18 or spread < 1e-9:
        return None
    s = float((xa * xb).sum() / (xa * xa).sum())
    if not np.isfinite(s) or s <= 0:
        return None
    t = b.mean(0) - s * R @ a.mean(0)
    residual = float(np.sqrt(((s * xa - xb) ** 2).sum(1).mean())) / spread
    return R, t, s, residual


def similarity_moved(world_T_cam: np.ndarray, R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """Camera pose ``world_T_cam`` (4, 4) moved by the similarity ``(R, t, s)``: rotation
    ``R @ R_cam``, position ``s R c + t``."""
    return make_T(R @ world_T_cam[:3, :3], s * R @ world_T_cam[:3, 3] + t)
