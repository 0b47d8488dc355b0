"""Initialisation of the GTSAM trackers: from a static start, and from a moving one.

**Static** (:func:`detect_static`, :func:`static_state`): over at least ``min_s`` seconds
the gyro and accelerometer barely vary and the image does not move. At rest the
accelerometer reads ``-R^T g + b_a``, so gravity in the body frame is the mean specific
force (the accelerometer bias along gravity cannot be told from it and is set to zero), and
the gyro bias is the mean angular rate. The state is that rotation (yaw 0), zero velocity
and zero position.

**Moving** (:func:`structure_from_motion`, :func:`gyro_bias_from_rotations`,
:func:`align_visual_inertial`): VINS-Mono's recipe.

1. Up-to-scale structure from motion over the keyframes of a window: the essential matrix
   between the first keyframe and the latest one with enough rotation-compensated parallax,
   triangulation, PnP for the other keyframes, more triangulation, and a GTSAM bundle
   adjustment (first pose fixed, scale fixed by the reference pair's distance).
2. Gyro bias: the relative rotations of the structure from motion against the gyro's
   (least squares over the bias).
3. Linear alignment in the first camera's frame ``c0``: velocities ``v_k``, gravity ``g``
   and scale ``s`` from GTSAM's preintegration model between consecutive keyframes
   (``p_j = p_i + v_i dt + g dt^2 / 2 + R_i dp``, ``v_j = v_i + g dt + R_i dv``), with body
   positions ``p_k = s pbar_ck - R_k t_bc``; then again with ``|g|`` fixed (two tangent
   parameters, iterated).
4. Checks: positive scale, ``|g|`` of the free solve within ``gravity_tolerance`` of the
   rig's. The tracker then optimises the window with every factor and checks it again.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .backend import lm_params
from .frontend import KeyframeTracks
from .imu import ImuBuffer, gravity_aligned_rotation, rotation_between

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- static start

def detect_static(buffer: ImuBuffer, t0_ns: int, t1_ns: int, gyro_std_max: float = 0.02,
                  accel_std_max: float = 0.25, min_samples: int = 20) -> bool:
    """Whether the IMU samples of ``[t0, t1]`` look like a rig at rest."""
    _, w, a = buffer.window(t0_ns, t1_ns)
    if len(w) < min_samples:
        return False
    return bool(w.std(0).max() < gyro_std_max and a.std(0).max() < accel_std_max
                and np.linalg.norm(w.mean(0)) < 0.2)


def static_state(buffer: ImuBuffer, t0_ns: int, t1_ns: int, gravity_world: np.ndarray):
    """``(world_R_body, gyro_bias (3,), gravity_body (3,))`` from samples at rest in ``[t0, t1]``."""
    _, w, a = buffer.window(t0_ns, t1_ns)
    a_mean = a.mean(0)
    R = gravity_aligned_rotation(a_mean, gravity_world)
    g_body = -a_mean / np.linalg.norm(a_mean) * np.linalg.norm(gravity_world)
    return R, w.mean(0), g_body


# ---------------------------------------------------------------------------- moving start

@dataclass
class SfmResult:
    """Up-to-scale camera poses ``c0_T_ck`` (K, 4, 4) and points ``{track id: (3,) in c0}``."""

    c0_T_c: np.ndarray
    points: dict
    ref_pair: tuple
    reproj_px: float


def _common(a: KeyframeTracks, b: KeyframeTracks):
    ids, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
    return ids, a.uv[ia], b.uv[ib]


def _normalise(uv: np.ndarray, K_inv: np.ndarray) -> np.ndarray:
    return (np.column_stack([uv, np.ones(len(uv))]) @ K_inv.T)[:, :2]


def rotation_compensated_parallax(uv_a: np.ndarray, uv_b: np.ndarray, a_R_b: np.ndarray | None,
                                  K: np.ndarray) -> float:
    """Median pixel displacement of matches once the rotation ``a_R_b`` is removed."""
    if len(uv_a) == 0:
        return 0.0
    if a_R_b is None:
        return float(np.median(np.linalg.norm(uv_b - uv_a, axis=1)))
    rays = np.column_stack([uv_a, np.ones(len(uv_a))]) @ np.linalg.inv(K).T
    rot = rays @ a_R_b                         # b_R_a @ ray
    pred = (rot @ K.T)[:, :2] / np.maximum(rot[:, 2:3], 1e-6)
    return float(np.median(np.linalg.norm(uv_b - pred, axis=1)))


def triangulate(c_T_worlds: list[np.ndarray], xs_norm: list[np.ndarray]) -> np.ndarray:
    """Linear (DLT) triangulation of one point from normalised image points in several
    cameras ``c_T_world`` (4x4 each); returns the world point (3,)."""
    return triangulate_many(np.asarray(c_T_worlds, np.float64)[None], np.asarray(xs_norm, np.float64)[None])[0]


def triangulate_many(c_T_worlds_mn44: np.ndarray, xs_norm_mn2: np.ndarray) -> np.ndarray:
    """:func:`triangulate` of ``m`` points at once, each seen by ``n`` cameras: ``c_T_world``
    (m, n, 4, 4) and normalised image points (m, n, 2); returns (m, 3) world points, NaN where
    the solution is at infinity. One batched SVD (the same per point as one at a time)."""
    P = c_T_worlds_mn44[..., :3, :]                                                   # (m, n, 3, 4)
    x = xs_norm_mn2
    A = np.stack([x[..., 0:1] * P[..., 2, :] - P[..., 0, :], x[..., 1:2] * P[..., 2, :] - P[..., 1, :]], axis=2)
    X = np.linalg.svd(A.reshape(len(A), -1, 4), full_matrices=False)[2][:, -1]       # (m, 4)
    finite = np.abs(X[:, 3]) > 1e-12
    return np.where(finite[:, None], X[:, :3] / np.where(finite, X[:, 3], 1.0)[:, None], np.nan)


def _check_point(X: np.ndarray, c_T_worlds, xs_norm, max_err: float, min_depth: float = 1e-3) -> bool:
    if not np.isfinite(X).all():
        return False
    for T, x in zip(c_T_worlds, xs_norm):
        p = T[:3, :3] @ X + T[:3, 3]
        if p[2] <= min_depth:
            return False
        if np.linalg.norm(p[:2] / p[2] - x) > max_err:
            return False
    return True


def pnp(points_world: np.ndarray, uv: np.ndarray, K: np.ndarray, guess_c_T_w: np.ndarray,
        threshold_px: float, min_inliers: int = 6, iterations: int = 50) -> np.ndarray | None:
    """``c_T_world`` (4x4) of a camera seeing ``points_world`` (N, 3) at ``uv`` (N, 2): RANSAC
    PnP from ``guess_c_T_w``; None with fewer than ``min_inliers`` inliers."""
    rvec0, _ = cv2.Rodrigues(guess_c_T_w[:3, :3])
    ok, rvec, tvec, inl = cv2.solvePnPRansac(np.asarray(points_world, np.float64), np.asarray(uv, np.float64), K,
                                             None, rvec0.copy(), guess_c_T_w[:3, 3].reshape(3, 1).copy(),
                                             useExtrinsicGuess=True, iterationsCount=iterations,
                                             reprojectionError=threshold_px, confidence=0.99,
                                             flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or inl is None or len(inl) < min_inliers or not np.isfinite(tvec).all():
        return None
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.reshape(3)
    return T


def structure_from_motion(kfs: list[KeyframeTracks], K: np.ndarray, cam_rotations: list[np.ndarray] | None,
                          min_parallax_px: float = 20.0, min_common: int = 30,
                          max_reproj_px: float = 2.0, diagonal_damping: bool = False) -> SfmResult | None:
    """Up-to-scale poses and points of ``kfs`` (see the module docstring), or None.

    Args:
        cam_rotations: ``ck_R_ck+1`` from the gyro per consecutive pair (parallax only).
    """
    n = len(kfs)
    if n < 3:
        return None
    K_inv = np.linalg.inv(K)
    f = float(K[0, 0])
    # rotation of each keyframe camera relative to the first (gyro, for parallax)
    c0_R = [np.eye(3)]
    for i in range(1, n):
        c0_R.append(c0_R[-1] @ (cam_rotations[i - 1] if cam_rotations is not None else np.eye(3)))
    ref = None
    for j in range(n - 1, 0, -1):
        ids, ua, ub = _common(kfs[0], kfs[j])
        if len(ids) < min_common:
            continue
        par = rotation_compensated_parallax(ua, ub, c0_R[j] if cam_rotations is not None else None, K)
        if par >= min_parallax_px:
            ref = j
            break
    if ref is None:
        return None
    ids, ua, ub = _common(kfs[0], kfs[ref])
    xa, xb = _normalise(ua, K_inv), _normalise(ub, K_inv)
    E, mask = cv2.findEssentialMat(xa, xb, focal=1.0, pp=(0.0, 0.0), method=cv2.RANSAC, prob=0.999,
                                   threshold=1.0 / f)
    if E is None or E.shape != (3, 3):
        return None
    n_inl, R, t, mask_pose = cv2.recoverPose(E, xa, xb, focal=1.0, pp=(0.0, 0.0), mask=mask.copy())
    if n_inl < min_common * 0.6:
        return None
    cj_T_c0 = np.eye(4)
    cj_T_c0[:3, :3], cj_T_c0[:3, 3] = R, t.reshape(3)
    c_T_c0 = {0: np.eye(4), ref: cj_T_c0}
    points: dict[int, np.ndarray] = {}
    thr = max_reproj_px / f
    good = mask_pose.reshape(-1).astype(bool)
    for k in np.flatnonzero(good):
        X = triangulate([c_T_c0[0], c_T_c0[ref]], [xa[k], xb[k]])
        if _check_point(X, [c_T_c0[0], c_T_c0[ref]], [xa[k], xb[k]], thr):
            points[int(ids[k])] = X
    if len(points) < min_common * 0.5:
        return None
    order = list(range(1, ref)) + list(range(ref + 1, n))
    norm_uv = [_normalise(kf.uv, K_inv) for kf in kfs]
    for i in order:
        kf = kfs[i]
        sel = [k for k, tid in enumerate(kf.ids) if int(tid) in points]
        if len(sel) < 12:
            return None
        obj = np.array([points[int(kf.ids[k])] for k in sel])
        img = kf.uv[sel].astype(np.float64)
        # start from the nearest posed neighbour
        near = min(c_T_c0, key=lambda k: abs(k - i))
        T = pnp(obj, img, K, c_T_c0[near], max_reproj_px * 1.5, min_inliers=10, iterations=100)
        if T is None:
            return None
        c_T_c0[i] = T
        # triangulate the tracks this keyframe shares with posed ones
        for k, tid in enumerate(kf.ids):
            tid = int(tid)
            if tid in points:
                continue
            views, xs = [T], [norm_uv[i][k]]
            for m, Tm in c_T_c0.items():
                if m == i:
                    continue
                hit = np.flatnonzero(kfs[m].ids == tid)
                if hit.size:
                    views.append(Tm)
                    xs.append(norm_uv[m][hit[0]])
            if len(views) >= 2:
                X = triangulate(views, xs)
                if _check_point(X, views, xs, thr):
                    points[tid] = X
    poses = np.stack([np.linalg.inv(c_T_c0[i]) for i in range(n)])
    poses, points, err = bundle_adjust(kfs, poses, points, K, ref, diagonal_damping=diagonal_damping)
    if poses is None:
        return None
    return SfmResult(poses, points, (0, ref), err)


#: a point of the structure from motion closer to one of its cameras than this share of the
#: median depth is dropped (see bundle_adjust)
MIN_DEPTH_RATIO = 0.05


def bundle_adjust(kfs, c0_T_c: np.ndarray, points: dict, K: np.ndarray, ref: int, iterations: int = 30,
                  diagonal_damping: bool = False):
    """GTSAM bundle adjustment of the structure from motion: camera 0 fixed, the distance of
    camera ``ref`` fixed. Returns ``(poses, points, median reprojection px)`` (outliers dropped)."""
    import gtsam

    cal = gtsam.Cal3_S2(K[0, 0], K[1, 1], 0.0, K[0, 2], K[1, 2])
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.5),
                                           gtsam.noiseModel.Isotropic.Sigma(2, 1.0))
    g = gtsam.NonlinearFactorGraph()
    vals = gtsam.Values()
    n = len(kfs)
    for i in range(n):
        vals.insert(gtsam.symbol("c", i), gtsam.Pose3(c0_T_c[i]))
    for tid, X in points.items():
        vals.insert(gtsam.symbol("p", tid), np.asarray(X, np.float64))
    obs = []
    for i, kf in enumerate(kfs):
        for k, tid in enumerate(kf.ids):
            tid = int(tid)
            if tid in points:
                g.add(gtsam.GenericProjectionFactorCal3_S2(kf.uv[k].astype(np.float64), noise, gtsam.symbol("c", i),
                                                           gtsam.symbol("p", tid), cal))
                obs.append((i, tid, kf.uv[k]))
    g.add(gtsam.PriorFactorPose3(gtsam.symbol("c", 0), gtsam.Pose3(c0_T_c[0]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    dist = float(np.linalg.norm(c0_T_c[ref][:3, 3]))
    g.add(gtsam.RangeFactorPose3(gtsam.symbol("c", 0), gtsam.symbol("c", ref), dist,
                                 gtsam.noiseModel.Isotropic.Sigma(1, 1e-4 * max(dist, 1e-6))))
    params = lm_params(iterations, diagonal_damping, tolerance=None)
    try:
        est = gtsam.LevenbergMarquardtOptimizer(g, vals, params).optimize()
    except RuntimeError as exc:
        log.debug("init bundle adjustment failed: %s", exc)
        return None, None, np.inf
    poses = np.stack([est.atPose3(gtsam.symbol("c", i)).matrix() for i in range(n)])
    pts = {tid: np.asarray(est.atPoint3(gtsam.symbol("p", tid))) for tid in points}
    c_T_c0 = np.linalg.inv(poses)
    errs, depth = {}, {}   # per point: worst reprojection (px), nearest depth over its views
    for i, tid, uv in obs:
        p = c_T_c0[i, :3, :3] @ pts[tid] + c_T_c0[i, :3, 3]
        e = np.inf if p[2] <= 0 else float(np.linalg.norm(K[:2, :2] @ (p[:2] / p[2]) + K[:2, 2] - uv))
        errs[tid] = max(errs.get(tid, 0.0), e)
        depth[tid] = min(depth.get(tid, np.inf), float(p[2]))
    # a point that bundle adjustment slid along its ray onto a camera (near the epipole its
    # depth is barely observed) reprojects well but is degenerate: its projection Jacobians
    # blow up and the sliding window's linear system turns indeterminate
    median_depth = float(np.median(list(depth.values()))) if depth else 0.0
    keep = {tid: X for tid, X in pts.items()
            if errs.get(tid, np.inf) < 3.0 and depth.get(tid, 0.0) >= MIN_DEPTH_RATIO * median_depth}
    med = float(np.median([e for e in errs.values() if np.isfinite(e)])) if errs else np.inf
    return poses, keep, med


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def gyro_bias_from_rotations(buffer: ImuBuffer, times_ns: list[int], body_rotations: np.ndarray,
                             bias0: np.ndarray = np.zeros(3)) -> np.ndarray:
    """Gyro bias (3,) that makes the integrated gyro match ``b_i R b_i+1`` of consecutive
    keyframes (``body_rotations`` (K, 3, 3) are ``c0_R_bk``). Gauss-Newton, linearised."""
    pieces = [buffer.pieces(times_ns[i], times_ns[i + 1]) for i in range(len(times_ns) - 1)]
    rel = [body_rotations[i].T @ body_rotations[i + 1] for i in range(len(times_ns) - 1)]
    bg = np.asarray(bias0, np.float64).copy()

    def residuals(b):
        out = []
        for (w, _, dt), R in zip(pieces, rel):
            q = np.array([0.0, 0.0, 0.0, 1.0])
            if dt.size:
                qs = Rotation.from_rotvec((w - b) * dt[:, None]).as_quat()
                for qk in qs:
                    q = _quat_mul(q, qk)
            dR = Rotation.from_quat(q).as_matrix()
            out.append(Rotation.from_matrix(dR.T @ R).as_rotvec())
        return np.concatenate(out)

    for _ in range(4):
        r0 = residuals(bg)
        J = np.zeros((r0.size, 3))
        h = 1e-4
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            J[:, k] = (residuals(bg + d) - r0) / h
        step = np.linalg.lstsq(J, -r0, rcond=None)[0]
        bg = bg + step
        if np.linalg.norm(step) < 1e-6:
            break
    return bg


@dataclass
class Alignment:
    """Result of the linear visual-inertial alignment in the ``c0`` frame."""

    scale: float
    gravity_c0: np.ndarray        # (3,)
    velocities_c0: np.ndarray     # (K, 3)
    gravity_norm_free: float      # |g| of the unconstrained solve
    residual: float               # RMS of the position equations (m)


def _tangent_basis(g: np.ndarray) -> np.ndarray:
    a = g / np.linalg.norm(g)
    tmp = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    b1 = np.cross(a, tmp)
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(a, b1)
    return np.column_stack([b1, b2])


def align_visual_inertial(pims: list, dts: list[float], c0_R_b: np.ndarray, pbar_c: np.ndarray,
                          t_bc: np.ndarray, gravity_norm: float) -> Alignment | None:
    """Scale, gravity and velocities (see the module docstring, step 3).

    Args:
        pims: preintegrated measurements between consecutive keyframes (gyro bias applied).
        dts: their durations, seconds.
        c0_R_b: (K, 3, 3) body rotations in the first camera's frame.
        pbar_c: (K, 3) up-to-scale camera centres in that frame.
        t_bc: (3,) camera centre in the body frame (``imu_T_cam`` translation).
    """
    K = len(c0_R_b)
    if K < 3 or len(pims) != K - 1:
        return None
    dp = [np.asarray(p.deltaPij()) for p in pims]
    dv = [np.asarray(p.deltaVij()) for p in pims]

    def build(fixed_g: np.ndarray | None, basis: np.ndarray | None):
        n_g = 3 if fixed_g is None else 2
        nx = 3 * K + n_g + 1
        rows, rhs = [], []
        for i in range(K - 1):
            j = i + 1
            dt = dts[i]
            Ri, Rj = c0_R_b[i], c0_R_b[j]
            # position: s (pbar_j - pbar_i) - v_i dt - g dt^2/2 = R_i dp + (R_j - R_i) t_bc
            A = np.zeros((3, nx))
            A[:, 3 * i:3 * i + 3] = -np.eye(3) * dt
            b = Ri @ dp[i] + (Rj - Ri) @ t_bc
            if fixed_g is None:
                A[:, 3 * K:3 * K + 3] = -0.5 * np.eye(3) * dt * dt
            else:
                A[:, 3 * K:3 * K + 2] = -0.5 * dt * dt * basis
                b = b + 0.5 * dt * dt * fixed_g
            A[:, -1] = pbar_c[j] - pbar_c[i]
            rows.append(A)
            rhs.append(b)
            # velocity: v_j - v_i - g dt = R_i dv
            A = np.zeros((3, nx))
            A[:, 3 * i:3 * i + 3] = -np.eye(3)
            A[:, 3 * j:3 * j + 3] = np.eye(3)
            b = Ri @ dv[i]
            if fixed_g is None:
                A[:, 3 * K:3 * K + 3] = -np.eye(3) * dt
            else:
                A[:, 3 * K:3 * K + 2] = -dt * basis
                b = b + dt * fixed_g
            rows.append(A)
            rhs.append(b)
        A = np.vstack(rows)
        b = np.concatenate(rhs)
        x = np.linalg.lstsq(A, b, rcond=None)[0]
        res = A @ x - b
        pos_res = np.concatenate([res[6 * i:6 * i + 3] for i in range(K - 1)])
        return x, float(np.sqrt(np.mean(pos_res ** 2)))

    x, _ = build(None, None)
    g_free = x[3 * K:3 * K + 3]
    s = float(x[-1])
    g_norm_free = float(np.linalg.norm(g_free))
    if not np.isfinite(x).all() or g_norm_free < 1e-6:
        return None
    g = g_free / g_norm_free * gravity_norm
    res = np.inf
    for _ in range(4):
        basis = _tangent_basis(g)
        x, res = build(g, basis)
        g = g + basis @ x[3 * K:3 * K + 2]
        g = g / np.linalg.norm(g) * gravity_norm
    s = float(x[-1])
    v = x[:3 * K].reshape(K, 3)
    return Alignment(s, g, v, g_norm_free, res)


def bracketed(errors: dict[float, float], failed_ratio: float) -> bool:
    """Whether the best of ``errors`` ``{scale: window error}`` lies between two tried scales
    whose solves did not fail (each at most ``failed_ratio`` times the best error): the search
    has a minimum between them and need not look further out."""
    scales = sorted(errors)
    i = min(range(len(scales)), key=lambda k: errors[scales[k]])
    if i == 0 or i == len(scales) - 1:
        return False
    limit = failed_ratio * errors[scales[i]]
    return errors[scales[i - 1]] <= limit and errors[scales[i + 1]] <= limit


def refine_scale(errors: dict[float, float], tolerance: float = 1e-3) -> float | None:
    """The next scale to try: the vertex, in log scale, of the parabola through the best of
    ``errors`` ``{scale: window error}`` and its two neighbours (clipped inside them), or half
    (twice) the smallest (largest) tried scale when that one is the best; None when the
    vertex is within ``tolerance`` (relative) of a tried scale."""
    scales = sorted(errors)
    i = min(range(len(scales)), key=lambda k: errors[scales[k]])
    if i == 0:
        return scales[0] / 2
    if i == len(scales) - 1:
        return scales[-1] * 2
    x = np.log(scales[i - 1:i + 2])
    y = np.array([errors[s] for s in scales[i - 1:i + 2]])
    denom = (x[1] - x[0]) * (y[1] - y[2]) - (x[1] - x[2]) * (y[1] - y[0])
    if abs(denom) < 1e-12:
        return None
    num = (x[1] - x[0]) ** 2 * (y[1] - y[2]) - (x[1] - x[2]) ** 2 * (y[1] - y[0])
    vertex = float(np.clip(x[1] - 0.5 * num / denom, x[0] + 0.1 * (x[1] - x[0]), x[2] - 0.1 * (x[2] - x[1])))
    scale = float(np.exp(vertex))
    return None if any(abs(np.log(scale / s)) < tolerance for s in scales) else scale


def world_from_c0(gravity_c0: np.ndarray, gravity_world: np.ndarray) -> np.ndarray:
    """``world_R_c0``: the smallest rotation taking the estimated gravity onto the world's."""
    return rotation_between(np.asarray(gravity_c0, np.float64), np.asarray(gravity_world, np.float64))
