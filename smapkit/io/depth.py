"""Depth PNGs and a run's ``keyframes/`` folder.

Formats:
    depth PNG    16-bit single-channel, millimetres (``DEPTH_PNG_SCALE`` units per metre),
                 0 = invalid, clipped at 65.535 m.
    keyframes/   ``depth/<ts>.png`` and optional ``fused/<ts>.png``, ``poses.txt`` (TUM, one
                 row appended per written keyframe; the last row of a timestamp wins, so a
                 keyframe re-written after bundle adjustment keeps its newest pose) and
                 ``camera.txt`` (``width height fx fy cx cy`` of the depth maps); the whole
                 ``poses.txt`` is rewritten atomically per keyframe.

Writers are atomic (:mod:`smapkit.io.atomic`). Unreadable input raises
:class:`smapkit.core.errors.DataError` naming the file (and line).
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from smapkit.core.errors import DataError
from smapkit.core.geometry import quat_to_rotation
from smapkit.core.types import PinholeCamera
from smapkit.io.atomic import atomic_write_bytes, atomic_write_text
from smapkit.io.trajectory import parse_tum_row, read_rows, tum_row

DEPTH_PNG_SCALE = 1000.0  # PNG units per metre (millimetres)


# --------------------------------------------------------------------------- depth PNGs

def encode_depth_png(depth: np.ndarray, scale: float = DEPTH_PNG_SCALE) -> np.ndarray:
    """HxW float metres -> HxW uint16 (``round(depth * scale)``, 0 where invalid, clipped)."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be HxW, got shape {d.shape}")
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    return np.clip(np.round(d * scale), 0, 65535).astype(np.uint16)


def write_depth_png(path: str | Path, depth: np.ndarray, scale: float = DEPTH_PNG_SCALE) -> None:
    """Write HxW float32 metres as a 16-bit PNG in millimetres (atomically)."""
    import cv2

    ok, buf = cv2.imencode(".png", encode_depth_png(depth, scale))
    if not ok:
        raise OSError(f"PNG encoding failed for {path}")
    atomic_write_bytes(path, buf.tobytes())


def read_depth_png(path: str | Path, scale: float = DEPTH_PNG_SCALE) -> np.ndarray:
    """Read a 16-bit depth PNG -> HxW float32 metres (0 = invalid).

    Raises DataError when the file is unreadable, not 16-bit single-channel, or plainly not
    in the given units (every valid value at most 20 units, e.g. metres stored as integers).
    """
    import cv2

    path = Path(path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    if raw is None:
        raise DataError(path, "cannot read depth image (missing or not an image file)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(path, f"depth PNG must be 16-bit single-channel, got {raw.dtype} with shape "
                              f"{raw.shape}")
    valid = raw[raw > 0]
    if valid.size and int(valid.max()) <= 20 and scale >= 1000:
        raise DataError(path, f"depth values are at most {int(valid.max())} units; they look like "
                              f"metres, not 1/{scale:g} m (millimetres)")
    return (raw.astype(np.float32) / np.float32(scale)).astype(np.float32)


# --------------------------------------------------------------------------- keyframes

class KeyframeRecord(NamedTuple):
    """One keyframe read back from ``keyframes/``: depth (H, W) float32 metres, pose (4, 4)."""

    timestamp_ns: int
    depth: np.ndarray
    world_T_cam: np.ndarray
    camera: PinholeCamera
    fused_depth: np.ndarray | None


def _camera_text(camera: PinholeCamera) -> str:
    return (f"{camera.width} {camera.height} {camera.fx!r} {camera.fy!r} {camera.cx!r} "
            f"{camera.cy!r}\n")


def read_camera_txt(path: str | Path) -> PinholeCamera:
    """Read ``width height fx fy cx cy`` (one line)."""
    path = Path(path)
    try:
        fields = path.read_text().split()
        w, h = int(fields[0]), int(fields[1])
        fx, fy, cx, cy = (float(v) for v in fields[2:6])
        if len(fields) != 6 or w <= 0 or h <= 0 or fx <= 0 or fy <= 0:
            raise ValueError
    except (OSError, ValueError, IndexError):
        raise DataError(path, "expected one line 'width height fx fy cx cy' with positive "
                              "size and focal lengths") from None
    return PinholeCamera(w, h, fx, fy, cx, cy)


def write_keyframe(folder: str | Path, timestamp_ns: int, depth: np.ndarray, world_T_cam: np.ndarray,
                   camera: PinholeCamera, fused_depth: np.ndarray | None = None) -> None:
    """Write one keyframe into ``folder`` (the run's ``keyframes/``).

    Args:
        depth: HxW float32 metres predicted for the keyframe (0 = invalid).
        world_T_cam: 4x4 pose of the keyframe.
        camera: intrinsics at the depth map's resolution (stored once in ``camera.txt``).
        fused_depth: HxW float32 metres rendered from the fused map, when available.
    """
    folder = Path(folder)
    depth = np.asarray(depth)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth shape {depth.shape} does not match the camera "
                         f"{camera.width}x{camera.height}")
    cam_path = folder / "camera.txt"
    if cam_path.is_file():
        existing = read_camera_txt(cam_path)
        if _camera_text(existing) != _camera_text(camera.undistorted()):
            raise DataError(cam_path, f"keyframe camera {camera} differs from the stored one "
                                      f"{existing}; all keyframe depth maps of a run share one camera")
    else:
        atomic_write_text(cam_path, _camera_text(camera))
    ts = int(timestamp_ns)
    write_depth_png(folder / "depth" / f"{ts}.png", depth)
    if fused_depth is not None:
        if np.shape(fused_depth) != depth.shape:
            raise ValueError(f"fused depth shape {np.shape(fused_depth)} differs from depth "
                             f"{depth.shape}")
        write_depth_png(folder / "fused" / f"{ts}.png", fused_depth)
    row = tum_row(ts, world_T_cam) + "\n"
    poses_path = folder / "poses.txt"    # rewritten whole (atomically), never half a row
    previous = poses_path.read_bytes() if poses_path.is_file() else b""
    atomic_write_bytes(poses_path, previous + row.encode())


def read_keyframes(folder: str | Path) -> list[KeyframeRecord]:
    """Read ``keyframes/`` -> records sorted by timestamp (last pose row of a timestamp wins).

    Raises DataError for a missing ``poses.txt``/``camera.txt``, a pose without a depth PNG,
    or an unreadable file.
    """
    folder = Path(folder)
    poses_path = folder / "poses.txt"
    if not poses_path.is_file():
        raise DataError(poses_path, "missing; a keyframes folder needs poses.txt, camera.txt and depth/")
    camera = read_camera_txt(folder / "camera.txt")
    path, rows = read_rows(poses_path, None)
    by_ts: dict[int, tuple[int, np.ndarray]] = {}
    for line, f in rows:
        ts, v = parse_tum_row(path, line, f)
        if not np.isfinite(v).all() or np.linalg.norm(v[3:]) < 1e-6:
            raise DataError(path, "pose must be finite with a non-zero quaternion", line=line)
        T = np.eye(4)
        T[:3, :3] = quat_to_rotation(v[3:])
        T[:3, 3] = v[:3]
        by_ts[ts] = (line, T)
    out = []
    for ts in sorted(by_ts):
        line, T = by_ts[ts]
        dpath = folder / "depth" / f"{ts}.png"
        if not dpath.is_file():
            raise DataError(poses_path, f"keyframe {ts} has no depth map {dpath}", line=line)
        depth = read_depth_png(dpath)
        if depth.shape != (camera.height, camera.width):
            raise DataError(dpath, f"depth is {depth.shape[1]}x{depth.shape[0]} but camera.txt says "
                                   f"{camera.width}x{camera.height}")
        fpath = folder / "fused" / f"{ts}.png"
        fused = read_depth_png(fpath) if fpath.is_file() else None
        out.append(KeyframeRecord(ts, depth, T, camera, fused))
    return out
