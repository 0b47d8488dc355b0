"""The checks of a recording behind ``python -m smapkit.check`` (the list is in
:mod:`smapkit.check`): each adds findings, OK, WARN or FAIL with a fix, to a :class:`Report`;
:func:`check_dataset` runs them all on a built dataset.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from smapkit.datasets.depth import DEPTH_MEDIAN_RANGE_M

GRAVITY = 9.81


@dataclass
class Finding:
    status: str   # OK | WARN | FAIL
    topic: str
    message: str
    fix: str = ""


class Report:
    def __init__(self) -> None:
        self.findings: list[Finding] = []

    def add(self, status: str, topic: str, message: str, fix: str = "") -> None:
        self.findings.append(Finding(status, topic, message, fix))

    @property
    def failures(self) -> int:
        return sum(f.status == "FAIL" for f in self.findings)

    @property
    def warnings(self) -> int:
        return sum(f.status == "WARN" for f in self.findings)

    def text(self) -> str:
        lines = []
        for f in self.findings:
            lines.append(f"  {f.status:<5} {f.topic:<12} {f.message}")
            if f.fix:
                lines.append(f"  {'':<5} {'':<12} fix: {f.fix}")
        lines.append(f"summary: {self.failures} failure(s), {self.warnings} warning(s)")
        return "\n".join(lines)


# ----------------------------------------------------------------------------- checks

def frame_timestamps(dataset, limit: int = 5000) -> np.ndarray:
    """The selected frames' timestamps (ns), without loading images where the loader knows them."""
    if hasattr(dataset, "records"):
        return np.array([r.timestamp_ns for r in dataset.records], np.int64)
    if hasattr(dataset, "timestamps_ns"):
        return np.asarray(dataset.timestamps_ns, np.int64)
    out = []
    for i, frame in enumerate(dataset):
        if i >= limit:
            break
        out.append(frame.timestamp_ns)
    return np.array(out, np.int64)


def check_timestamps(report: Report, ts: np.ndarray) -> None:
    if len(ts) < 2:
        report.add("WARN", "timestamps", f"only {len(ts)} frame(s)", "a sequence needs many frames")
        return
    dt = np.diff(ts) * 1e-9
    median = float(np.median(dt))
    rate = 1.0 / median if median > 0 else math.inf
    duration = (ts[-1] - ts[0]) * 1e-9
    if not 0.5 <= rate <= 1000:
        report.add("FAIL", "timestamps", f"median frame interval {median:.3g} s ({rate:.3g} Hz) is implausible",
                   "timestamps must be integer nanoseconds (EuRoC) or seconds with decimals (TUM); a "
                   "factor of 1e9 or 1e3 off means the wrong unit")
        return
    gaps = np.flatnonzero(dt > 3 * median)
    report.add("OK", "timestamps", f"{len(ts)} frames over {duration:.1f} s at {rate:.1f} Hz")
    if len(gaps):
        worst = int(gaps[np.argmax(dt[gaps])])
        report.add("WARN", "timestamps", f"{len(gaps)} gap(s) longer than 3 frame intervals; the longest, "
                                         f"{dt[worst]:.2f} s, after frame {worst}",
                   "dropped frames hurt tracking; check the recording or cut the sequence with "
                   "dataset.start / dataset.max_frames")


def check_intrinsics(report: Report, camera) -> None:
    w, h = camera.width, camera.height
    fov = math.degrees(2 * math.atan(w / (2 * camera.fx)))
    report.add("OK", "intrinsics", f"{w}x{h}, fx={camera.fx:.1f} fy={camera.fy:.1f} cx={camera.cx:.1f} "
                                   f"cy={camera.cy:.1f} (horizontal field of view {fov:.0f} deg)")
    if not 25 <= fov <= 150:
        report.add("WARN", "intrinsics", f"a {fov:.0f} deg field of view is unusual",
                   "fx, fy must be in pixels of this image size (rescale K when the images were resized)")
    if abs(camera.fx / camera.fy - 1) > 0.1:
        report.add("WARN", "intrinsics", f"fx/fy = {camera.fx / camera.fy:.2f}: pixels are far from square",
                   "check the order of the K entries (fx, fy, cx, cy)")
    if not (0.25 * w <= camera.cx <= 0.75 * w and 0.25 * h <= camera.cy <= 0.75 * h):
        report.add("WARN", "intrinsics", f"principal point ({camera.cx:.0f}, {camera.cy:.0f}) is far from the "
                                         f"image centre ({w / 2:.0f}, {h / 2:.0f})",
                   "cx, cy are in pixels of this image size; swapped width/height or resized images "
                   "move them")


def check_frames(report: Report, dataset, frames: list, max_pairs: int = 4) -> None:
    """Images, depth units and pose convention on the first frames."""
    from smapkit.datasets.folder import depth_agreement

    if not frames:
        report.add("FAIL", "images", "no frame could be read", "check the image files (see the skips above)")
        return
    first = frames[0]
    kind = "RGB" if first.image.ndim == 3 else "gray"
    report.add("OK", "images", f"{first.image.shape[1]}x{first.image.shape[0]} {kind} {first.image.dtype}")
    with_depth = [f for f in frames if f.gt_depth is not None]
    if not with_depth:
        report.add("OK", "depth", "no depth maps (depth metrics will not be computed)")
    else:
        valid = with_depth[0].gt_depth[with_depth[0].gt_depth > 0]
        median = float(np.median(valid)) if valid.size else 0.0
        lo, hi = DEPTH_MEDIAN_RANGE_M
        status = "OK" if lo <= median <= hi else "WARN"
        report.add(status, "depth", f"median depth {median:.2f} m, {valid.size / with_depth[0].gt_depth.size:.0%} "
                                    f"of pixels valid", "" if status == "OK" else
                   "depth must be in the loader's unit (mm for EuRoC/folder, 1/5000 m for TUM)")
    posed = [f for f in frames if f.gt_world_T_cam is not None]
    if not posed:
        return
    pairs = [(a, b) for a, b in zip(with_depth, with_depth[3:]) if a.gt_world_T_cam is not None
             and b.gt_world_T_cam is not None]
    if not pairs:
        report.add("OK", "poses", f"{len(posed)}/{len(frames)} of the first frames have a pose (no depth to "
                                  f"check the convention)")
        return
    step = max(1, len(pairs) // max_pairs)
    given, inverted = [], []
    for a, b in pairs[::step][:max_pairs]:
        given.append(depth_agreement(a.gt_depth, b.gt_depth, a.camera, a.gt_world_T_cam, b.gt_world_T_cam))
        inverted.append(depth_agreement(a.gt_depth, b.gt_depth, a.camera, np.linalg.inv(a.gt_world_T_cam),
                                        np.linalg.inv(b.gt_world_T_cam)))
    g, i = float(np.mean(given)), float(np.mean(inverted))
    if g >= 0.5 and g >= i:
        report.add("OK", "poses", f"camera-to-world: neighbouring depth maps agree for {g:.0%} of pixels "
                                  f"under the given poses ({i:.0%} if inverted)")
    elif i >= 0.5 and i - g >= 0.25:
        report.add("FAIL", "poses", f"the poses look world-to-camera: depth agrees for {i:.0%} of pixels with "
                                    f"the inverted poses but {g:.0%} with the given ones",
                   "poses must be camera-to-world (world_T_cam); invert them (folder loader: "
                   "dataset.pose_convention=world_to_camera)")
    else:
        report.add("WARN", "poses", f"neighbouring depth maps agree for only {g:.0%} of pixels under the "
                                    f"given poses ({i:.0%} inverted)",
                   "check that poses and depth belong to the same camera (body vs camera frame: T_BS), "
                   "share its timestamps, and are in metres")


def check_imu(report: Report, dataset, ts: np.ndarray) -> None:
    imu = getattr(dataset, "imu", None)
    if imu is None or len(imu) == 0:
        report.add("OK", "imu", "no IMU (tracker=gtsam_vio, the default, needs one: map with tracker=gtsam_vo, "
                                "or with ground-truth poses tracker=groundtruth)")
        return
    rate = imu.rate_hz
    noise = dataset.rig.imu_noise
    report.add("OK", "imu", f"{len(imu)} samples at {rate:.0f} Hz")
    if noise is not None and abs(rate - noise.rate_hz) > 0.2 * noise.rate_hz:
        report.add("WARN", "imu", f"the samples come at {rate:.0f} Hz but the calibration says "
                                  f"{noise.rate_hz:.0f} Hz", "fix rate_hz in imu0/sensor.yaml; the noise "
                                                             "densities are scaled with it")
    if len(ts) and (imu.timestamps_ns[0] > ts[0] or imu.timestamps_ns[-1] < ts[-1]):
        report.add("WARN", "imu", "the IMU does not cover every frame's time "
                                  f"(IMU {imu.timestamps_ns[0] * 1e-9:.3f}-{imu.timestamps_ns[-1] * 1e-9:.3f} s, "
                                  f"frames {ts[0] * 1e-9:.3f}-{ts[-1] * 1e-9:.3f} s)",
                   "camera and IMU must share one clock; trim the sequence with dataset.start")
    norm = float(np.median(np.linalg.norm(imu.accel, axis=1)))
    if abs(norm - GRAVITY) <= 1.0:
        report.add("OK", "imu", f"median accelerometer norm {norm:.2f} m/s^2 (gravity)")
    elif abs(norm - 1.0) <= 0.15:
        report.add("FAIL", "imu", f"median accelerometer norm {norm:.2f}: the accelerometer is in g",
                   "multiply the accelerations by 9.81 (m/s^2 expected)")
    else:
        report.add("WARN", "imu", f"median accelerometer norm {norm:.2f} m/s^2 is far from gravity (9.81)",
                   "accelerations must be specific force in m/s^2, gravity included")
    gyro = float(np.percentile(np.linalg.norm(imu.gyro, axis=1), 95))
    if gyro > 10:
        report.add("WARN", "imu", f"95th-percentile rotation rate {gyro:.1f}: looks like deg/s",
                   "angular velocities must be in rad/s (divide by 57.3)")


def check_scale(report: Report, depth_range: Optional[tuple[float, float]]) -> None:
    """An SfM model's scale from its sparse points' depth range (COLMAP)."""
    if depth_range is None:
        return
    lo, hi = depth_range
    if 0.1 <= lo and hi <= 20.0:
        report.add("OK", "scale", f"sparse points lie {lo:.2f}-{hi:.2f} m in front of the cameras (5-95%)")
    else:
        report.add("WARN", "scale", f"sparse points lie {lo:.3g}-{hi:.3g} model units in front of the cameras: "
                                    f"not an indoor scene in metres", "set dataset.scale=<metres per model unit> "
                                    "(from a known distance), or mvs.min_depth / mvs.max_depth and the voxel size "
                                    "to the model's units")


#: median speed (m/s) and turn rate (deg/s) beyond which a recording is fast for a hand-held
#: or MAV camera (EuRoC V1_02 "medium", in ../shared: 0.92 m/s and 30 deg/s, 90th percentiles
#: 1.53 and 58; the shared HoloLens walk at the folder's default 30 fps: 2.26 m/s, 117 deg/s)
FAST_MOTION = (1.5, 90.0)


def check_motion(report: Report, gt: Optional[tuple[np.ndarray, np.ndarray]]) -> None:
    """Median speed and turn rate of the ground-truth poses ``gt = (ts (N,) ns, (N, 4, 4))``."""
    if gt is None or len(gt[0]) < 3:
        return
    from smapkit.core.geometry import rotation_angle_deg

    ts, poses = gt
    dt = np.diff(np.asarray(ts, np.int64)) * 1e-9
    moved = dt > 0
    if not moved.any():
        return
    step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    angle = rotation_angle_deg(np.einsum("nji,njk->nik", poses[:-1, :3, :3], poses[1:, :3, :3]))
    speed = float(np.median(step[moved] / dt[moved]))
    turn = float(np.median(angle[moved] / dt[moved]))
    message = f"the ground truth moves {speed:.2f} m/s and turns {turn:.0f} deg/s (medians at the frame times)"
    if speed > FAST_MOTION[0] or turn > FAST_MOTION[1]:
        report.add("WARN", "motion", message + ": fast for a hand-held or MAV camera",
                   "if the timestamps are not the recording's (a folder without timestamps.txt puts frame i "
                   "at i / dataset.fps), give its real rate: dataset.fps=...; the trackers' keyframe rules "
                   "are in seconds")
    else:
        report.add("OK", "motion", message)


def check_dataset(dataset, frames_to_read: int = 40) -> Report:
    """Every check on a built dataset (see the module docs)."""
    report = Report()
    report.add("OK", "layout", f"read by the {getattr(dataset, 'name', type(dataset).__name__)} loader")
    n = len(dataset)
    report.add("OK" if n else "FAIL", "frames", f"{n} frames selected", "" if n else "the folder holds no frames")
    skipped = dataset.skipped
    for reason, count in skipped.items():
        report.add("WARN", "frames", f"{count} skipped: {reason}", "see the loader's warning for the first file")
    ts = frame_timestamps(dataset)
    check_timestamps(report, ts)
    check_intrinsics(report, dataset.rig.camera)
    frames = []
    for i, frame in enumerate(dataset):
        if i >= frames_to_read:
            break
        frames.append(frame)
    check_frames(report, dataset, frames)
    check_imu(report, dataset, ts)
    check_scale(report, getattr(dataset, "depth_range_m", None))
    gt = dataset.groundtruth_trajectory()
    count = 0 if gt is None else len(gt[0])
    report.add("OK", "groundtruth", f"{count}/{n} frames have a ground-truth pose" if count else
               "no ground-truth poses (tracking metrics will not be computed)")
    check_motion(report, gt)
    for extra, value in dataset.skipped.items():
        if extra not in skipped:  # skips found while reading frames
            report.add("WARN", "frames", f"{value} skipped: {extra}")
    return report
