"""Trajectory metrics: ATE after Umeyama alignment (SE3 / Sim3 / none) and RPE.

Conventions follow the ``evo`` package so that the numbers agree with ``evo_ape`` /
``evo_rpe`` on the same files (checked in tests/evaluation/test_trajectory.py):

* association: each pose of the *shorter* trajectory is matched to the nearest timestamp
  of the longer one, kept when the gap is ``<= max_diff`` (ties go to the earlier stamp);
* alignment: Umeyama's least-squares ``dst ~ s R src + t`` on the matched positions,
  applied to the estimate (``gt_T_est``);
* ATE: statistics of ``|| p_gt - (s R p_est + t) ||`` over the matched poses;
* RPE: pairs ``(i, i + delta)`` for ``i = 0, delta, 2 delta, ...`` over the matched poses,
  error pose ``E = (gt_i^-1 gt_j)^-1 (est_i^-1 est_j)``; its translation norm and rotation
  angle. Rigid alignment leaves RPE unchanged; with Sim3 the estimate's translations are
  scaled by ``s`` first.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import invert_pose, rotation_angle_deg

ALIGN_MODES = ("se3", "sim3", "none")


def umeyama_alignment(src: np.ndarray, dst: np.ndarray,
                      with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991).

    Args:
        src: (N, 3) points to be moved. dst: (N, 3) target points.
        with_scale: estimate ``s``; otherwise ``s = 1`` (rigid).

    Returns:
        R (3, 3) rotation, t (3,), s float.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"src and dst must both be (N, 3), got {src.shape} and {dst.shape}")
    n = len(src)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = float((xs * xs).sum()) / n
    cov = xd.T @ xs / n
    U, d, Vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(np.float64).eps) < 2:
        raise SmapkitError(f"cannot align {n} positions: they are (nearly) collinear or identical; "
                           "use --align none or a longer trajectory")
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(d) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def associate(ts_a_ns: np.ndarray, ts_b_ns: np.ndarray,
              max_diff_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Match timestamps: each stamp of the shorter list to the nearest of the longer one.

    Args:
        ts_a_ns, ts_b_ns: (N,), (M,) int nanoseconds, each sorted ascending.
        max_diff_ns: largest accepted gap.

    Returns:
        (idx_a, idx_b) int arrays of equal length, in increasing order of the shorter list.
    """
    a = np.asarray(ts_a_ns, dtype=np.int64).reshape(-1)
    b = np.asarray(ts_b_ns, dtype=np.int64).reshape(-1)
    swap = len(b) < len(a)
    q, ref = (b, a) if swap else (a, b)
    if len(q) == 0 or len(ref) == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty
    if (np.diff(ref) < 0).any():
        raise ValueError("timestamps must be sorted ascending")
    hi = np.clip(np.searchsorted(ref, q, side="right"), 0, len(ref) - 1)
    lo = np.clip(hi - 1, 0, len(ref) - 1)
    d_hi = np.abs(ref[hi] - q)
    d_lo = np.abs(q - ref[lo])
    best = np.where(d_hi < d_lo, hi, lo)
    gap = np.minimum(d_hi, d_lo)
    keep = gap <= int(max_diff_ns)
    iq, iref = np.nonzero(keep)[0], best[keep]
    return (iref, iq) if swap else (iq, iref)


@dataclass(frozen=True)
class TrajectoryAlignment:
    """Matched poses and the similarity ``gt_T_est`` that maps the estimate onto the GT.

    Attributes:
        est_idx, gt_idx: (K,) indices of the matched poses.
        R: (3, 3), t: (3,), scale: float with ``p_gt ~ scale R p_est + t``.
        align: "se3", "sim3" or "none".
    """

    est_idx: np.ndarray
    gt_idx: np.ndarray
    R: np.ndarray
    t: np.ndarray
    scale: float
    align: str

    @property
    def matrix(self) -> np.ndarray:
        """4x4 similarity ``[[s R, t], [0, 1]]``."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t
        return M

    def apply_points(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in the estimate's world -> the ground truth's world."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def apply_poses(self, world_T_cam: np.ndarray) -> np.ndarray:
        """(N, 4, 4) estimated poses -> rigid poses in the GT world (positions scaled)."""
        P = np.array(world_T_cam, dtype=np.float64, copy=True).reshape(-1, 4, 4)
        out = np.tile(np.eye(4), (len(P), 1, 1))
        out[:, :3, :3] = self.R @ P[:, :3, :3]
        out[:, :3, 3] = self.apply_points(P[:, :3, 3])
        return out


def align_trajectories(est_ts, est_world_T_cam, gt_ts, gt_poses, align: str = "se3",
                       max_diff_s: float = 0.01) -> TrajectoryAlignment:
    """Associate two trajectories by time and fit the alignment of the estimate to the GT.

    Args:
        est_ts, gt_ts: (N,), (M,) int nanoseconds, sorted.
        est_world_T_cam, gt_poses: (N, 4, 4), (M, 4, 4).
        align: "se3" (rigid), "sim3" (with scale) or "none".
        max_diff_s: largest timestamp gap of a matched pair, seconds.
    """
    if align not in ALIGN_MODES:
        raise SmapkitError(f"unknown alignment {align!r}; choose one of {', '.join(ALIGN_MODES)}")
    est_poses = np.asarray(est_world_T_cam, dtype=np.float64).reshape(-1, 4, 4)
    gt_poses = np.asarray(gt_poses, dtype=np.float64).reshape(-1, 4, 4)
    ie, ig = associate(est_ts, gt_ts, int(round(max_diff_s * 1e9)))
    need = 1 if align == "none" else 3
    if len(ie) < need:
        raise SmapkitError(f"only {len(ie)} estimated poses have a ground-truth pose within "
                           f"{max_diff_s} s (need {need}); check that both use the same clock "
                           "(nanoseconds vs seconds) or raise the time tolerance")
    if align == "none":
        R, t, s = np.eye(3), np.zeros(3), 1.0
    else:
        R, t, s = umeyama_alignment(est_poses[ie, :3, 3], gt_poses[ig, :3, 3], align == "sim3")
    return TrajectoryAlignment(ie, ig, R, t, float(s), align)


def ate(est_ts, est_world_T_cam, gt_ts, gt_poses, align: str = "se3",
        max_diff_s: float = 0.01) -> dict:
    """Absolute trajectory error of the positions after alignment.

    Returns:
        dict(ate_rmse_m, ate_mean_m, ate_median_m, align, scale, matched).
    """
    al = align_trajectories(est_ts, est_world_T_cam, gt_ts, gt_poses, align, max_diff_s)
    return ate_from_alignment(al, est_world_T_cam, gt_poses)


def ate_from_alignment(al: TrajectoryAlignment, est_world_T_cam, gt_poses) -> dict:
    """ATE for an already computed alignment (see :func:`ate`)."""
    est = np.asarray(est_world_T_cam, dtype=np.float64).reshape(-1, 4, 4)[al.est_idx, :3, 3]
    gt = np.asarray(gt_poses, dtype=np.float64).reshape(-1, 4, 4)[al.gt_idx, :3, 3]
    err = np.linalg.norm(gt - al.apply_points(est), axis=1)
    return {"ate_rmse_m": float(np.sqrt(np.mean(err * err))), "ate_mean_m": float(np.mean(err)),
            "ate_median_m": float(np.median(err)), "align": al.align, "scale": al.scale,
            "matched": int(len(err))}


def rpe(est_ts, est_world_T_cam, gt_ts, gt_poses, delta: int = 1, align: str = "se3",
        max_diff_s: float = 0.01) -> dict:
    """Relative pose error over matched poses ``delta`` frames apart.

    Returns:
        dict(rpe_trans_rmse_m, rpe_rot_rmse_deg, rpe_delta, rpe_pairs).
    """
    al = align_trajectories(est_ts, est_world_T_cam, gt_ts, gt_poses, align, max_diff_s)
    return rpe_from_alignment(al, est_world_T_cam, gt_poses, delta)


def rpe_from_alignment(al: TrajectoryAlignment, est_world_T_cam, gt_poses, delta: int = 1) -> dict:
    """RPE for an already computed alignment (see :func:`rpe`)."""
    if int(delta) < 1:
        raise SmapkitError(f"RPE delta must be a positive number of frames, got {delta}")
    delta = int(delta)
    est = al.apply_poses(np.asarray(est_world_T_cam)[al.est_idx])
    gt = np.asarray(gt_poses, dtype=np.float64).reshape(-1, 4, 4)[al.gt_idx]
    i = np.arange(0, len(est), delta)
    i, j = i[:-1], i[1:]
    if len(i) == 0:
        raise SmapkitError(f"RPE needs more than {delta} matched poses, got {len(est)}")
    gt_rel = invert_pose(gt[i]) @ gt[j]
    est_rel = invert_pose(est[i]) @ est[j]
    E = invert_pose(gt_rel) @ est_rel
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    rot_deg = rotation_angle_deg(E[:, :3, :3])
    return {"rpe_trans_rmse_m": float(np.sqrt(np.mean(trans ** 2))),
            "rpe_rot_rmse_deg": float(np.sqrt(np.mean(rot_deg ** 2))),
            "rpe_delta": delta, "rpe_pairs": int(len(i))}
