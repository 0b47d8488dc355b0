"""Trajectory files.

Formats:
    TUM          ``t[s] x y z qx qy qz qw`` per row (``#`` comments), ``t`` written from the
                 integer nanoseconds with all nine decimals (no float rounding); a run's
                 ``trajectory.txt`` and ``keyframes/poses.txt``.
    EuRoC ASL    ``t[ns],px,py,pz,qw,qx,qy,qz[,...]`` csv (read only; ground truth).

Writers are atomic (:mod:`smapkit.io.atomic`). Unreadable input raises
:class:`smapkit.core.errors.DataError` naming the file and line.
"""
from __future__ import annotations

import logging
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from smapkit.core.errors import DataError
from smapkit.core.geometry import quat_to_rotation, rotation_to_quat
from smapkit.io.atomic import atomic_write_text

log = logging.getLogger(__name__)

TUM_HEADER = "# timestamp[s] tx ty tz qx qy qz qw"


def timestamp_ns(text: str, path: Path, line: int, ns_per_unit: int = 1_000_000_000) -> int:
    """Exact integer nanoseconds of a timestamp written in seconds (or ns with ``ns_per_unit=1``)."""
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise DataError(path, f"timestamp {text!r} is not a number", line=line) from None
    if not value.is_finite():
        raise DataError(path, f"timestamp {text!r} is not finite", line=line)
    if not value.is_zero() and value.adjusted() + len(str(ns_per_unit)) - 1 >= 30:   # 1e30 ns: 3e13 years
        raise DataError(path, f"timestamp {text!r} is out of range", line=line)
    return int((value * ns_per_unit).to_integral_value())


def ns_to_seconds_text(ts_ns: int) -> str:
    """Integer nanoseconds -> seconds with all nine decimals (``-1.500000000``)."""
    ts_ns = int(ts_ns)
    sign = "-" if ts_ns < 0 else ""
    s, ns = divmod(abs(ts_ns), 1_000_000_000)
    return f"{sign}{s}.{ns:09d}"


def tum_row(ts_ns: int, world_T_cam: np.ndarray, q_xyzw: np.ndarray | None = None) -> str:
    """One TUM row (no newline); ``q_xyzw`` when already computed from the rotation."""
    T = np.asarray(world_T_cam, dtype=np.float64)
    q = rotation_to_quat(T[:3, :3]) if q_xyzw is None else q_xyzw
    return f"{ns_to_seconds_text(ts_ns)} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q))


def parse_tum_row(path: Path, line: int, fields: list[str]) -> tuple[int, np.ndarray]:
    """The fields of one TUM row -> (ts_ns, (7,) float64 ``x y z qx qy qz qw``); checks the
    count and that the values are numbers (not that they are finite)."""
    if len(fields) != 8:
        raise DataError(path, f"expected 8 values 't x y z qx qy qz qw', got {len(fields)}", line=line)
    ts = timestamp_ns(fields[0], path, line)
    try:
        values = np.array([float(v) for v in fields[1:]], dtype=np.float64)
    except ValueError:
        raise DataError(path, "pose values must be numbers", line=line) from None
    return ts, values


def read_rows(path: str | Path, sep: str | None) -> tuple[Path, list[tuple[int, list[str]]]]:
    """Non-blank, non-comment rows of a text table -> (path, [(line number, fields)])."""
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


def write_tum_trajectory(path: str | Path, timestamps_ns, world_T_cam) -> None:
    """Write ``t[s] x y z qx qy qz qw`` rows; ``timestamps_ns`` (N,) int, ``world_T_cam`` (N, 4, 4)."""
    ts = np.asarray(timestamps_ns, dtype=np.int64).reshape(-1)
    poses = np.asarray(world_T_cam, dtype=np.float64).reshape(-1, 4, 4)
    if len(ts) != len(poses):
        raise ValueError(f"{len(ts)} timestamps but {len(poses)} poses")
    q = rotation_to_quat(poses[:, :3, :3]) if len(poses) else np.zeros((0, 4))
    rows = [TUM_HEADER] + [tum_row(t, T, qi) for t, T, qi in zip(ts, poses, q)]
    atomic_write_text(path, "\n".join(rows) + "\n")


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file ``t[s] x y z qx qy qz qw`` -> (ts_ns (N,) int64, world_T_cam (N, 4, 4))."""
    path, rows = read_rows(path, None)
    lines, ts, vals = [], [], []
    for line, f in rows:
        t, v = parse_tum_row(path, line, f)
        ts.append(t)
        vals.append(v)
        lines.append(line)
    v = np.asarray(vals, dtype=np.float64).reshape(-1, 7)
    return _poses_from_rows(path, lines, ts, v[:, :3], v[:, 3:7])


def read_euroc_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read EuRoC ASL csv ``t[ns],px,py,pz,qw,qx,qy,qz[,extra...]`` (e.g.
    ``state_groundtruth_estimate0/data.csv``) -> (ts_ns (N,), world_T_body (N, 4, 4))."""
    path, rows = read_rows(path, ",")
    lines, ts, vals = [], [], []
    for line, f in rows:
        if len(f) < 8:
            raise DataError(path, f"expected at least 8 comma-separated values "
                                  f"'t[ns],px,py,pz,qw,qx,qy,qz', got {len(f)}", line=line)
        ts.append(timestamp_ns(f[0], path, line, ns_per_unit=1))
        try:
            vals.append([float(v) for v in f[1:8]])
        except ValueError:
            raise DataError(path, "pose values must be numbers", line=line) from None
        lines.append(line)
    v = np.asarray(vals, dtype=np.float64).reshape(-1, 7)
    q_xyzw = v[:, [4, 5, 6, 3]]
    return _poses_from_rows(path, lines, ts, v[:, :3], q_xyzw)


def read_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file or an EuRoC ASL csv, told apart by commas in the first data row."""
    p, rows = read_rows(path, None)
    if not rows:
        raise DataError(p, "no trajectory rows found (expected one pose per line)")
    if "," in " ".join(rows[0][1]):
        return read_euroc_trajectory(p)
    return read_tum_trajectory(p)
