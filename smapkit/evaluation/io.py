"""Reading and writing the outputs of a run (the DESIGN.md contract).

Formats:
    trajectory.txt   TUM: ``t[s] x y z qx qy qz qw`` per row, ``t`` written from the integer
                     nanoseconds with all nine decimals (no float rounding).
    EuRoC ASL csv    ``t[ns],px,py,pz,qw,qx,qy,qz[,...]`` (read only; ground truth).
    keyframes/       ``depth/<ts>.png`` and optional ``fused/<ts>.png`` (16-bit millimetres,
                     0 = invalid, clipped at 65.535 m), ``poses.txt`` (TUM, one row appended
                     per written keyframe; the last row of a timestamp wins, so a keyframe
                     re-written after bundle adjustment keeps its newest pose) and
                     ``camera.txt`` (``width height fx fy cx cy`` of the depth maps); the
                     whole ``poses.txt`` is rewritten atomically per keyframe.
    mesh.ply         binary little-endian PLY, float32 ``x y z``, uchar ``red green blue``
                     (when the mesh has colours), faces as ``uchar`` count + ``int`` indices.
                     Meshes and point clouds are read (PLY only) through Open3D; whatever
                     Open3D prints while reading (a truncated file) becomes a DataError, as
                     it would otherwise return uninitialised values. Output printed by other
                     threads during that short read is taken for Open3D's: read meshes
                     outside the running pipeline.
    metrics.json     written atomically; non-finite numbers become ``null``.

Every writer goes through a temporary file and ``os.replace``, so an interrupted run never
leaves a half-written file under the final name. Unreadable input raises
:class:`smapkit.core.errors.DataError` naming the file (and line).
"""
from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import sys
import tempfile
import threading
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import NamedTuple

import numpy as np

from smapkit.core.errors import DataError
from smapkit.core.geometry import quat_to_rotation, rotation_to_quat
from smapkit.core.types import Mesh, PinholeCamera

log = logging.getLogger(__name__)

DEPTH_PNG_SCALE = 1000.0  # PNG units per metre (millimetres)


# --------------------------------------------------------------------------- helpers

def _atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}-{threading.get_ident()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():  # the write failed: leave no temporary file behind
            tmp.unlink()


def _timestamp_ns(text: str, path: Path, line: int, ns_per_unit: int = 1_000_000_000) -> int:
    """Exact integer nanoseconds of a timestamp written in seconds (or ns with ``ns_per_unit=1``)."""
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise DataError(path, f"timestamp {text!r} is not a number", line=line) from None
    if not value.is_finite():
        raise DataError(path, f"timestamp {text!r} is not finite", line=line)
    return int((value * ns_per_unit).to_integral_value())


def _seconds_to_ns(text: str, path: Path, line: int) -> int:
    return _timestamp_ns(text, path, line)


def _ns_to_seconds_text(ts_ns: int) -> str:
    ts_ns = int(ts_ns)
    sign = "-" if ts_ns < 0 else ""
    s, ns = divmod(abs(ts_ns), 1_000_000_000)
    return f"{sign}{s}.{ns:09d}"


def _poses_from_rows(path: Path, lines: list[int], ts: list[int], xyz: np.ndarray,
                     q_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check the rows (finite, unit-able quaternions, increasing time) and build 4x4 poses.
    Rows repeating the previous timestamp are dropped with a counted warning."""
    if not ts:
        raise DataError(path, "no trajectory rows found (expected one pose per line)")
    bad = ~np.isfinite(xyz).all(axis=1) | ~np.isfinite(q_xyzw).all(axis=1)
    if bad.any():
        raise DataError(path, "pose values must be finite numbers", line=lines[int(np.argmax(bad))])
    norm = np.linalg.norm(q_xyzw, axis=1)
    if (norm < 1e-6).any():
        raise DataError(path, "quaternion has zero norm", line=lines[int(np.argmax(norm < 1e-6))])
    ts_arr = np.asarray(ts, dtype=np.int64)
    step = np.diff(ts_arr)
    if (step < 0).any():
        k = int(np.argmax(step < 0)) + 1
        raise DataError(path, "timestamps go backwards; sort the rows by time", line=lines[k])
    keep = np.ones(len(ts_arr), bool)
    keep[1:] = step > 0
    if not keep.all():
        first = lines[int(np.argmax(~keep))]
        log.warning("%s: skipped %d row(s) repeating the previous timestamp (first at line %d); "
                    "the first row of each timestamp is kept", path, int((~keep).sum()), first)
    poses = np.tile(np.eye(4), (int(keep.sum()), 1, 1))
    poses[:, :3, :3] = quat_to_rotation(q_xyzw[keep])
    poses[:, :3, 3] = xyz[keep]
    return ts_arr[keep], poses


# --------------------------------------------------------------------------- trajectories

def write_tum_trajectory(path: str | Path, timestamps_ns, world_T_cam) -> None:
    """Write ``t[s] x y z qx qy qz qw`` rows; ``timestamps_ns`` (N,) int, ``world_T_cam`` (N, 4, 4)."""
    ts = np.asarray(timestamps_ns, dtype=np.int64).reshape(-1)
    poses = np.asarray(world_T_cam, dtype=np.float64).reshape(-1, 4, 4)
    if len(ts) != len(poses):
        raise ValueError(f"{len(ts)} timestamps but {len(poses)} poses")
    q = rotation_to_quat(poses[:, :3, :3]) if len(poses) else np.zeros((0, 4))
    rows = ["# timestamp[s] tx ty tz qx qy qz qw"]
    for t, T, qi in zip(ts, poses, q):
        vals = " ".join(f"{v:.9f}" for v in (*T[:3, 3], *qi))
        rows.append(f"{_ns_to_seconds_text(t)} {vals}")
    _atomic_write_bytes(path, ("\n".join(rows) + "\n").encode())


def _read_rows(path: str | Path, sep: str | None) -> tuple[Path, list[tuple[int, list[str]]]]:
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(path, f"cannot read trajectory file ({e.__class__.__name__}: {e})") from None
    rows = []
    for i, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        rows.append((i, [f.strip() for f in s.split(sep)] if sep else s.split()))
    return path, rows


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file ``t[s] x y z qx qy qz qw`` -> (ts_ns (N,) int64, world_T_cam (N, 4, 4))."""
    path, rows = _read_rows(path, None)
    lines, ts, vals = [], [], []
    for line, f in rows:
        if len(f) != 8:
            raise DataError(path, f"expected 8 values 't x y z qx qy qz qw', got {len(f)}", line=line)
        ts.append(_seconds_to_ns(f[0], path, line))
        try:
            vals.append([float(v) for v in f[1:]])
        except ValueError:
            raise DataError(path, "pose values must be numbers", line=line) from None
        lines.append(line)
    v = np.asarray(vals, dtype=np.float64).reshape(-1, 7)
    return _poses_from_rows(path, lines, ts, v[:, :3], v[:, 3:7])


def read_euroc_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read EuRoC ASL csv ``t[ns],px,py,pz,qw,qx,qy,qz[,extra...]`` (e.g.
    ``state_groundtruth_estimate0/data.csv``) -> (ts_ns (N,), world_T_body (N, 4, 4))."""
    path, rows = _read_rows(path, ",")
    lines, ts, vals = [], [], []
    for line, f in rows:
        if len(f) < 8:
            raise DataError(path, f"expected at least 8 comma-separated values "
                                  f"'t[ns],px,py,pz,qw,qx,qy,qz', got {len(f)}", line=line)
        ts.append(_ns_int(f[0], path, line))
        try:
            vals.append([float(v) for v in f[1:8]])
        except ValueError:
            raise DataError(path, "pose values must be numbers", line=line) from None
        lines.append(line)
    v = np.asarray(vals, dtype=np.float64).reshape(-1, 7)
    q_xyzw = v[:, [4, 5, 6, 3]]
    return _poses_from_rows(path, lines, ts, v[:, :3], q_xyzw)


def _ns_int(text: str, path: Path, line: int) -> int:
    return _timestamp_ns(text, path, line, ns_per_unit=1)


def read_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file or an EuRoC ASL csv, told apart by commas in the first data row."""
    p, rows = _read_rows(path, None)
    if not rows:
        raise DataError(p, "no trajectory rows found (expected one pose per line)")
    if "," in " ".join(rows[0][1]):
        return read_euroc_trajectory(p)
    return read_tum_trajectory(p)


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
    _atomic_write_bytes(path, buf.tobytes())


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
        _atomic_write_bytes(cam_path, _camera_text(camera).encode())
    ts = int(timestamp_ns)
    write_depth_png(folder / "depth" / f"{ts}.png", depth)
    if fused_depth is not None:
        if np.shape(fused_depth) != depth.shape:
            raise ValueError(f"fused depth shape {np.shape(fused_depth)} differs from depth "
                             f"{depth.shape}")
        write_depth_png(folder / "fused" / f"{ts}.png", fused_depth)
    T = np.asarray(world_T_cam, dtype=np.float64)
    q = rotation_to_quat(T[:3, :3])
    row = f"{_ns_to_seconds_text(ts)} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q)) + "\n"
    poses_path = folder / "poses.txt"    # rewritten whole (atomically), never half a row
    previous = poses_path.read_bytes() if poses_path.is_file() else b""
    _atomic_write_bytes(poses_path, previous + row.encode())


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
    path, rows = _read_rows(poses_path, None)
    by_ts: dict[int, tuple[int, np.ndarray]] = {}
    for line, f in rows:
        if len(f) != 8:
            raise DataError(path, f"expected 8 values 't x y z qx qy qz qw', got {len(f)}", line=line)
        try:
            v = np.array([float(x) for x in f[1:]])
        except ValueError:
            raise DataError(path, "pose values must be numbers", line=line) from None
        if not np.isfinite(v).all() or np.linalg.norm(v[3:]) < 1e-6:
            raise DataError(path, "pose must be finite with a non-zero quaternion", line=line)
        T = np.eye(4)
        T[:3, :3] = quat_to_rotation(v[3:])
        T[:3, 3] = v[:3]
        by_ts[_seconds_to_ns(f[0], path, line)] = (line, T)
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


# --------------------------------------------------------------------------- meshes

def write_mesh_ply(path: str | Path, mesh: Mesh) -> None:
    """Write ``mesh`` as binary little-endian PLY (float32 xyz, uchar rgb, int faces), atomically."""
    v = np.asarray(mesh.vertices, dtype="<f4").reshape(-1, 3)
    tri = np.asarray(mesh.triangles, dtype="<i4").reshape(-1, 3)
    colors = mesh.vertex_colors
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    header = ["ply", "format binary_little_endian 1.0", "comment written by smapkit",
              f"element vertex {len(v)}", "property float x", "property float y", "property float z"]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {len(tri)}", "property list uchar int vertex_indices", "end_header"]
    verts = np.empty(len(v), dtype=fields)
    verts["x"], verts["y"], verts["z"] = v[:, 0], v[:, 1], v[:, 2]
    if colors is not None:
        c = np.clip(np.round(np.asarray(colors, dtype=np.float64).reshape(-1, 3) * 255), 0, 255)
        if len(c) != len(v):
            raise ValueError(f"{len(c)} vertex colours for {len(v)} vertices")
        verts["red"], verts["green"], verts["blue"] = c[:, 0], c[:, 1], c[:, 2]
    faces = np.empty(len(tri), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = tri
    data = ("\n".join(header) + "\n").encode("ascii") + verts.tobytes() + faces.tobytes()
    _atomic_write_bytes(path, data)


def _ply_element_counts(path: Path, what: str) -> dict[str, int]:
    """Element counts declared in a PLY header (``{"vertex": N, "face": M}``)."""
    if not path.is_file():
        raise DataError(path, f"{what} file not found")
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            raise DataError(path, "not a PLY file (it does not start with 'ply')")
        for line_no, raw in enumerate(f, start=2):
            parts = raw.split()
            if parts == [b"end_header"]:
                return counts
            if parts[:1] == [b"element"]:
                try:
                    counts[parts[1].decode()] = int(parts[2])
                except (IndexError, ValueError, UnicodeDecodeError):
                    raise DataError(path, "malformed 'element' line in the PLY header",
                                    line=line_no) from None
            if line_no > 10_000:
                break
    raise DataError(path, "PLY header has no 'end_header' line")


@contextlib.contextmanager
def _capture_c_output():
    """Collect what C code (Open3D and its RPly) prints on file descriptors 1 and 2; the
    text lands in ``box[0]`` when the block ends."""
    box: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        try:
            yield box
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            text = re.sub(r"\x1b\[[0-9;]*m", "", tmp.read().decode(errors="replace"))
            lines = [ln.strip() for ln in text.splitlines() if ln.strip()
                     and "appears to be a geometry::PointCloud" not in ln]  # a valid point file
            box.append(" ".join(lines))


def _read_o3d(path: Path, what: str, reader):
    """Run an Open3D reader; any warning it prints (RPly errors, "Read PLY failed") means the
    file was not read completely, and Open3D may then hand back uninitialised values."""
    from smapkit.core.o3d import open3d

    o3d = open3d()
    counts = _ply_element_counts(path, what)
    with _capture_c_output() as box:
        geometry = reader(o3d, str(path))
    if box[0]:
        raise DataError(path, f"corrupt or truncated PLY: {box[0]}")
    return geometry, counts


def read_mesh_ply(path: str | Path) -> Mesh:
    """Read a PLY triangle mesh -> Mesh (colours in [0, 1] or None).

    A file with vertices but no faces gives a Mesh without triangles. Raises DataError for
    a file that is not PLY, or holds fewer vertices or faces than its header declares.
    """
    path = Path(path)
    m, counts = _read_o3d(path, "mesh", lambda o3d, p: o3d.io.read_triangle_mesh(p))
    vertices = np.asarray(m.vertices, dtype=np.float64)
    triangles = np.asarray(m.triangles, dtype=np.int64)
    n_v, n_f = counts.get("vertex", 0), counts.get("face", 0)
    if len(vertices) == 0 or len(vertices) != n_v or len(triangles) < n_f:
        raise DataError(path, f"read {len(vertices)} of {n_v} vertices and {len(triangles)} of "
                              f"{n_f} faces (truncated or corrupt PLY)")
    colors = np.asarray(m.vertex_colors, dtype=np.float64) if m.has_vertex_colors() else None
    return Mesh(vertices, triangles, colors)


def read_points_ply(path: str | Path) -> np.ndarray:
    """Read the vertices of a PLY point cloud or mesh -> (N, 3) float64."""
    path = Path(path)
    pc, counts = _read_o3d(path, "point", lambda o3d, p: o3d.io.read_point_cloud(p))
    pts = np.asarray(pc.points, dtype=np.float64)
    n_v = counts.get("vertex", 0)
    if len(pts) == 0 or len(pts) != n_v:
        raise DataError(path, f"read {len(pts)} of {n_v} vertices (truncated or corrupt PLY)")
    return pts


# --------------------------------------------------------------------------- metrics.json

def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    return x


def write_metrics_json(path: str | Path, metrics: dict) -> None:
    """Write ``metrics`` as indented JSON via a temporary file and ``os.replace``."""
    text = json.dumps(_jsonable(metrics), indent=2, allow_nan=False)
    _atomic_write_bytes(path, (text + "\n").encode())


def read_metrics_json(path: str | Path) -> dict:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise DataError(path, f"cannot read metrics JSON ({e})") from None
