"""Camera-IMU time offset: a calibration step over a recording.

    python -m smapkit_plugins.trackers.gtsam_vio.time_offset PATH [--max-offset 0.15]

Frame-to-frame camera rotations come from the KLT tracks (essential matrix, RANSAC); the gyro
gives the same rotations between the frame times shifted by a candidate offset ``td``
(IMU time = camera timestamp + ``td``). The offset minimises the robust (median) angle between
the two over all frame pairs: a grid over ``[-max_offset, max_offset]`` at 1 ms, refined by a
parabola through the best three. Pass the result as ``tracker.time_offset_s``.
"""
from __future__ import annotations

import argparse

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .frontend import Frontend, FrontendConfig
from .imu import ImuBuffer


def visual_rotations(frames, K: np.ndarray, width: int, height: int, min_tracks: int = 30):
    """``[(t0_ns, t1_ns, c0_R_c1)]`` for consecutive frames with enough parallax-free tracks."""
    fe = Frontend(FrontendConfig(max_features=200), K, width, height)
    K_inv = np.linalg.inv(K)
    out = []
    prev = None
    for f in frames:
        tr = fe.process(f.image)
        if prev is not None:
            ids, ia, ib = np.intersect1d(prev[1], tr.ids, assume_unique=True, return_indices=True)
            if len(ids) >= min_tracks:
                xa = (np.column_stack([prev[2][ia], np.ones(len(ia))]) @ K_inv.T)[:, :2]
                xb = (np.column_stack([tr.uv[ib], np.ones(len(ib))]) @ K_inv.T)[:, :2]
                E, mask = cv2.findEssentialMat(xa, xb, focal=1.0, pp=(0.0, 0.0), method=cv2.RANSAC,
                                               prob=0.999, threshold=1.0 / K[0, 0])
                if E is not None and E.shape == (3, 3):
                    _, R, _, _ = cv2.recoverPose(E, xa, xb, focal=1.0, pp=(0.0, 0.0), mask=mask)
                    out.append((prev[0], f.timestamp_ns, R.T))     # recoverPose: x1 = R x0 -> c0_R_c1 = R^T
        prev = (f.timestamp_ns, tr.ids.copy(), tr.uv.copy())
    return out


def offset_cost(pairs, buffer: ImuBuffer, R_bc: np.ndarray, td_s: float, bias=np.zeros(3)) -> float:
    """Median angle (rad) between visual and gyro frame-to-frame rotations at offset ``td``."""
    from .imu import gyro_rotation

    td = int(round(td_s * 1e9))
    errs = []
    for t0, t1, R_vis in pairs:
        R_gyro_cam = R_bc.T @ gyro_rotation(buffer, t0 + td, t1 + td, bias) @ R_bc
        errs.append(Rotation.from_matrix(R_gyro_cam.T @ R_vis).magnitude())
    return float(np.median(errs)) if errs else np.inf


def estimate_time_offset(frames, K, width, height, buffer: ImuBuffer, R_bc: np.ndarray,
                         max_offset_s: float = 0.15, step_s: float = 0.001) -> tuple[float, float, int]:
    """``(offset_s, median angle deg at it, frame pairs used)``."""
    pairs = visual_rotations(frames, K, width, height)
    grid = np.arange(-max_offset_s, max_offset_s + 1e-12, step_s)
    costs = np.array([offset_cost(pairs, buffer, R_bc, td) for td in grid])
    i = int(np.argmin(costs))
    td = float(grid[i])
    if 0 < i < len(grid) - 1:
        a, b, c = costs[i - 1], costs[i], costs[i + 1]
        den = a - 2 * b + c
        if den > 0:
            td += 0.5 * (a - c) / den * step_s
    return td, float(np.degrees(costs[i])), len(pairs)


def main(argv=None) -> None:
    from smapkit.datasets.euroc import EurocConfig, EurocDataset

    ap = argparse.ArgumentParser(description="Estimate the camera-IMU time offset of an EuRoC-layout recording")
    ap.add_argument("path")
    ap.add_argument("--max-offset", type=float, default=0.15)
    ap.add_argument("--max-frames", type=int, default=None)
    args = ap.parse_args(argv)
    ds = EurocDataset(EurocConfig(path=args.path, max_frames=args.max_frames))
    if ds.imu is None:
        raise SystemExit(f"{args.path}: no IMU stream (mav0/imu0)")
    buf = ImuBuffer(ds.rig.imu_noise.rate_hz if ds.rig.imu_noise else 200.0, keep_s=1e6)
    buf.add(zip(ds.imu.timestamps_ns, ds.imu.gyro, ds.imu.accel))
    cam = ds.rig.camera
    td, err, n = estimate_time_offset(ds, cam.K, cam.width, cam.height, buf, np.asarray(ds.rig.imu_T_cam)[:3, :3],
                                      args.max_offset)
    print(f"time offset {td * 1e3:+.1f} ms (IMU time = camera timestamp + offset; median rotation "
          f"disagreement {err:.3f} deg over {n} frame pairs): tracker.time_offset_s={td:.4f}")


if __name__ == "__main__":
    main()
