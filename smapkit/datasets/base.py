"""Shared helpers of the dataset loaders, and the bad-input policy they all follow.

Every loader is a :class:`smapkit.core.interfaces.Dataset` built as ``Loader(config)``. It reads
its index files and calibration when it is built (so a bad dataset fails at once) and loads
images and depth maps lazily, one frame at a time, in ``__iter__``.

Stream conventions
------------------
- ``start``, ``stride``, ``max_frames`` select ``frames[start::stride][:max_frames]``.
- ``Frame.index`` counts the frames actually yielded (0, 1, 2, ...).
- ``Frame.imu`` holds the IMU samples with ``prev_ts < t <= ts``, where ``prev_ts`` is the
  timestamp of the previously *yielded* frame (so with ``stride > 1`` or a skipped frame no
  sample is lost). The first yielded frame gets no samples: the stream starts at it.
- ``Frame.gt_world_T_cam`` is the camera-to-world pose of the camera, interpolated to the
  frame time (linear position, slerp rotation) when the ground truth is a time series; it is
  None outside the ground truth's coverage or across a gap longer than the loader's
  ``groundtruth_max_gap_s`` (that is not counted as a skip).
- ``groundtruth_trajectory()`` gives the ground-truth camera poses at the selected frames'
  timestamps (frames without ground truth left out), so estimates associate exactly.

Bad-input policy
----------------
Each problem either raises :class:`smapkit.core.errors.DataError` naming the file (and line), or
is a documented skip: counted in ``dataset.skipped`` (reason -> count) and logged with
``logging.warning`` once per reason.

==============================================================  =================================
problem                                                         outcome
==============================================================  =================================
dataset path missing or not a folder                            DataError with the expected layout
calibration file missing, unreadable or lacking a field         DataError
row with too few columns, an empty field or a non-number        DataError (file:line)
... unless it is the file's last row (an interrupted write)     skip the row, count
timestamps that decrease                                        DataError (file:line)
a timestamp repeated                                            skip the repeat (keep the first)
NaN / inf in an IMU or ground-truth row                         skip the row, count
image listed in an index but the file is missing                skip the frame, count (at build)
image present but unreadable (corrupt)                          skip the frame, count (during
                                                                iteration: the stream then yields
                                                                fewer than ``len()`` frames)
image not 8-bit, or of a size other than the calibration's      DataError
depth map missing or unreadable, or no depth within the         keep the frame without depth,
association tolerance (TUM, ETH3D)                              count
depth map not 16-bit                                            DataError
depth map in plainly wrong units                                DataError (first map, at build)
per-frame pose file missing or holding inf / NaN (ScanNet,      skip the frame, count
7-Scenes)
poses.txt with a non-rigid pose, or not one pose per image      DataError (file:line)
rotation (pose file, calibration, quaternion) off orthonormal   repaired to the nearest rotation,
by at most 1e-2                                                 reported once (:class:`RotationCheck`)
... by more, or a reflection                                    DataError (file[:line])
poses that look world-to-camera (folder loader)                 DataError (see folder.py)
==============================================================  =================================

Depth from another camera than the colour one (7-Scenes, a folder with ``K_depth.txt``) is
resampled into the colour camera (:class:`DepthToColour`), so ``Frame.gt_depth`` always lies
on ``Frame.camera``'s grid; ``dataset.depth_camera`` names the sensor's own camera.

The selection ``start``/``stride``/``max_frames`` applies to the frames as listed, before
frames with missing files are dropped, so ``start`` always means the same frame.

Depth units are checked on the first depth map when the dataset is built: the median of its
valid pixels, converted with the loader's scale, must lie in [0.1, 10] m, which holds for
indoor RGB-D data. TUM-style 1/5000 m read as millimetres grows 5x (a scene with a median
beyond 2 m is caught); millimetres read as 1/5000 m shrink 5x (caught only below 0.5 m).
``check_depth_units=false`` turns the check off.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Iterator, Optional, Sequence

import cv2
import numpy as np
from omegaconf import MISSING

from smapkit.core.errors import DataError, SmapkitError
from smapkit.core.interfaces import Dataset
from smapkit.core.types import Frame, ImuSample, PinholeCamera, SensorRig

log = logging.getLogger("smapkit.datasets")

#: plausible median of a depth map (m) in an indoor RGB-D dataset
DEPTH_MEDIAN_RANGE_M = (0.1, 10.0)


@dataclass
class DatasetConfig:
    """Fields every loader has."""

    path: str = MISSING                # dataset folder
    start: int = 0                     # first frame to use (index into the full stream)
    stride: int = 1                    # use every stride-th frame
    max_frames: Optional[int] = None   # stop after this many frames (None: all)


def as_config(config, cls: type):
    """``config`` as an instance of the dataclass ``cls`` (accepts a DictConfig or dict too)."""
    if isinstance(config, cls):
        return config
    from omegaconf import OmegaConf

    if config is None:
        config = {}
    merged = OmegaConf.merge(OmegaConf.structured(cls), config)
    # to_container keeps a missing mandatory value as "???", which dataset_root reports
    return cls(**OmegaConf.to_container(merged, resolve=True, throw_on_missing=False))


def dataset_root(config: DatasetConfig, layout: str) -> Path:
    """The existing dataset folder of ``config.path``; DataError naming ``layout`` otherwise."""
    text = str(config.path) if config.path is not None else ""
    if text in ("", MISSING):
        raise DataError("<dataset.path>", f"no dataset path given; set dataset.path=/path/to/data "
                                          f"(expected layout: {layout})")
    root = Path(text).expanduser()
    if not root.is_dir():
        raise DataError(root, f"dataset folder not found; expected layout: {layout}")
    return root


def require_file(path: Path, what: str) -> Path:
    """``path`` if it is a file; DataError saying ``what`` it should be otherwise."""
    if not path.is_file():
        raise DataError(path, f"missing {what}")
    return path


def select_frames(items: Sequence, config: DatasetConfig) -> list:
    """``items[start::stride][:max_frames]`` with the config checked."""
    if config.start < 0 or config.stride < 1 or (config.max_frames is not None and config.max_frames < 0):
        raise SmapkitError(f"dataset: need start >= 0, stride >= 1, max_frames >= 0 or None; got "
                           f"start={config.start} stride={config.stride} max_frames={config.max_frames}")
    chosen = list(items[config.start::config.stride])
    return chosen if config.max_frames is None else chosen[:config.max_frames]


class SkipCounter:
    """Counts documented skips by reason and warns once per reason."""

    def __init__(self, dataset_name: str) -> None:
        self.dataset_name = dataset_name
        self.counts: dict[str, int] = {}

    def add(self, reason: str, where: str | Path, count: int = 1) -> None:
        if count <= 0:
            return
        if reason not in self.counts:
            log.warning("%s: skipping %s (first: %s); further ones are only counted in "
                        "dataset.skipped", self.dataset_name, reason, where)
        self.counts[reason] = self.counts.get(reason, 0) + count


# ----------------------------------------------------------------------------- text tables

@dataclass
class Table:
    """Data rows of a text file: ``rows[i]`` tokens from line ``lines[i]`` (1-based)."""

    path: Path
    lines: list[int]
    rows: list[list[str]]

    def __len__(self) -> int:
        return len(self.rows)

    def floats(self, columns: Sequence[int]) -> np.ndarray:
        """(N, len(columns)) float64; DataError naming the line of a token that is no number."""
        out = np.empty((len(self.rows), len(columns)))
        for i, row in enumerate(self.rows):
            try:
                out[i] = [float(row[c]) for c in columns]
            except ValueError:
                raise DataError(self.path, f"expected numbers in columns {list(columns)}, got "
                                           f"{' '.join(row)!r}", line=self.lines[i]) from None
        return out

    def times_ns(self, column: int, unit: str) -> np.ndarray:
        """(N,) int64 nanoseconds from a column in ``unit`` ``"ns"`` or ``"s"``, parsed exactly."""
        scale = Decimal(1) if unit == "ns" else Decimal(10) ** 9
        out = np.empty(len(self.rows), np.int64)
        for i, row in enumerate(self.rows):
            try:
                value = Decimal(row[column]) * scale
                out[i] = int(value.to_integral_value())
            except (InvalidOperation, ValueError, OverflowError):
                raise DataError(self.path, f"column {column} is not a timestamp in {unit}: "
                                           f"{row[column]!r}", line=self.lines[i]) from None
        return out

    def subset(self, keep: np.ndarray) -> "Table":
        idx = np.flatnonzero(keep)
        return Table(self.path, [self.lines[i] for i in idx], [self.rows[i] for i in idx])


def read_table(path: Path, min_columns: int, skips: SkipCounter, delimiter: str | None = None) -> Table:
    """Rows of a ``#``-commented text table (``delimiter`` None: whitespace).

    A row with fewer than ``min_columns`` non-empty fields is a DataError naming its line,
    unless it is the last row (skipped and counted as an interrupted write).
    """
    text = require_file(path, "file").read_text(errors="replace")
    lines, rows = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        tokens = [t.strip() for t in stripped.split(delimiter)]
        lines.append(number)
        rows.append(tokens)
    for i, tokens in enumerate(rows):
        if len(tokens) < min_columns or any(t == "" for t in tokens[:min_columns]):
            if i == len(rows) - 1:
                skips.add(f"truncated last row of {path.name}", f"{path}:{lines[i]}")
                lines.pop()
                rows.pop()
                break
            raise DataError(path, f"row has {len([t for t in tokens if t])} fields, expected "
                                  f"{min_columns}: {' '.join(tokens)!r}", line=lines[i])
    return Table(path, lines, rows)


def increasing(times_ns: np.ndarray, table: Table, skips: SkipCounter) -> np.ndarray:
    """Boolean keep-mask of ``times_ns``: a repeat is dropped (counted), a decrease is a DataError."""
    keep = np.ones(len(times_ns), bool)
    if len(times_ns) < 2:
        return keep
    steps = np.diff(times_ns)
    back = np.flatnonzero(steps < 0)
    if len(back):
        i = int(back[0]) + 1
        raise DataError(table.path, f"timestamp {times_ns[i]} is earlier than the previous row's "
                                    f"{times_ns[i - 1]}; rows must be in time order", line=table.lines[i])
    repeats = np.flatnonzero(steps == 0) + 1
    if len(repeats):
        keep[repeats] = False
        skips.add(f"repeated timestamp in {table.path.name}", f"{table.path}:{table.lines[repeats[0]]}",
                  len(repeats))
    return keep


def finite_rows(values: np.ndarray, table: Table, skips: SkipCounter) -> np.ndarray:
    """Keep-mask of rows of ``values`` without NaN / inf (the others counted)."""
    keep = np.isfinite(values).all(axis=1)
    bad = np.flatnonzero(~keep)
    if len(bad):
        skips.add(f"NaN/inf row in {table.path.name}", f"{table.path}:{table.lines[bad[0]]}", len(bad))
    return keep


def read_matrix(path: Path, shape: tuple[int, int], what: str) -> np.ndarray:
    """A whitespace/comma-separated matrix file of ``shape`` (values may span lines)."""
    text = require_file(path, what).read_text(errors="replace").replace(",", " ")
    try:
        values = np.array([float(t) for t in text.split()], np.float64)
    except ValueError:
        raise DataError(path, f"{what} must hold {shape[0]}x{shape[1]} numbers") from None
    if values.size != shape[0] * shape[1]:
        raise DataError(path, f"{what} must hold {shape[0]}x{shape[1]} = {shape[0] * shape[1]} numbers, "
                              f"found {values.size}")
    return values.reshape(shape)


# ----------------------------------------------------------------------------- poses

def poses_from_tq(t_n3: np.ndarray, q_xyzw_n4: np.ndarray) -> np.ndarray:
    """Positions (N, 3) and quaternions (N, 4) ``x y z w`` -> (N, 4, 4) float64 poses."""
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4), (len(t_n3), 1, 1))
    if len(t_n3):
        poses[:, :3, :3] = Rotation.from_quat(q_xyzw_n4).as_matrix()
        poses[:, :3, 3] = t_n3
    return poses


#: how far from a rotation a rotation read from a file may be (max |RᵀR - I|, or |q·q - 1| of
#: a quaternion) and still be repaired; see :class:`RotationCheck`
ROTATION_TOLERANCE = 1e-2
#: rotations within this of orthonormal are left as read and not counted: the rounding of a
#: text file with 6 significant digits (the real HoloLens excerpt: 8e-6), 10x inside is_rigid's 1e-4
ROUNDING_ERROR = 1e-5


class RotationCheck:
    """Rotations read from files (pose matrices, extrinsics, quaternions): repaired or refused.

    Real pose files are rarely orthonormal to 1e-4: the public 7-Scenes redkitchen seq-01 files
    reach max |RᵀR - I| = 3.8e-4 and |det - 1| = 5.4e-4, and ScanNet, COLMAP exports or a user's
    poses.txt written with few digits are alike. What a tracker returns must be rigid to 1e-4
    (:func:`smapkit.mapping.policy.is_rigid`), so every loader passes what it reads through here:

    - a matrix with ``max |RᵀR - I| <= ROTATION_TOLERANCE`` and ``det > 0`` is replaced by the
      nearest rotation (SVD, det +1: :func:`smapkit.core.geometry.nearest_rotation`), unless it is
      within ``ROUNDING_ERROR`` (1e-5) already: such a file is used exactly as written;
    - a quaternion with ``|q·q - 1| <= ROTATION_TOLERANCE`` is normalised (the same measure:
      ``q`` acts as ``|q|²`` times a rotation);
    - anything else, or a reflection (det < 0), is a one-line :class:`DataError` naming the file
      (and line).

    Why 1e-2: 25 times the worst real file seen, so the rounding and drift of real exports
    pass, while broken input lies far beyond (a matrix scaled by 1.1: 0.21; a 5 % shear: 0.05;
    a mistyped entry or a translation in a quaternion column: order 1). A repair changes the
    matrix entries by about half its error (5e-3 at the tolerance; 2e-4 for 7-Scenes).
    :meth:`report` logs once (per file or per dataset, as the loader calls it) how many
    rotations were repaired and the largest error.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.checked = 0       # rotations seen
        self.repaired = 0      # ... off orthonormal by more than ROUNDING_ERROR
        self.largest = 0.0     # largest error seen
        self.largest_at = ""

    def _note(self, errors: np.ndarray, path: str | Path, lines: Optional[Sequence[int]]) -> None:
        self.checked += len(errors)
        self.repaired += int((errors > ROUNDING_ERROR).sum())
        if len(errors) and errors.max() > self.largest:
            i = int(np.argmax(errors))
            self.largest = float(errors[i])
            self.largest_at = f"{path}:{lines[i]}" if lines is not None else str(path)

    def poses(self, T: np.ndarray, path: str | Path, lines: Optional[Sequence[int]] = None,
              what: str = "pose", hint: str = "") -> np.ndarray:
        """(N, 4, 4) (or one (4, 4)) transforms with their rotations repaired; DataError naming
        ``path`` (and ``lines[i]``) for one that is not within the tolerance of rigid."""
        from smapkit.core.geometry import nearest_rotation, orthonormality_error   # (imports torch)

        T = np.array(T, dtype=np.float64)
        single = T.ndim == 2
        T = T.reshape(-1, 4, 4)

        def fail(i: int, problem: str):
            raise DataError(path, f"not a rigid {what}: {problem}{hint}",
                            line=None if lines is None else lines[i])

        finite = np.isfinite(T).all(axis=(1, 2))
        if not finite.all():
            fail(int(np.argmin(finite)), "it holds inf / NaN")
        last = np.abs(T[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) <= 1e-6
        if not last.all():
            i = int(np.argmin(last))
            fail(i, f"its last row must be 0 0 0 1, not {' '.join(f'{v:g}' for v in T[i, 3])}")
        errors = orthonormality_error(T[:, :3, :3])
        bad = np.flatnonzero(errors > ROTATION_TOLERANCE)
        if len(bad):
            fail(int(bad[0]), f"its rotation is {errors[bad[0]]:.2g} off orthonormal (max |R^T R - I|; "
                              f"up to {ROTATION_TOLERANCE:g} is re-orthonormalised)")
        dets = np.linalg.det(T[:, :3, :3])
        if (dets <= 0).any():
            i = int(np.flatnonzero(dets <= 0)[0])
            fail(i, f"its rotation is a reflection (det {dets[i]:.3g}); a right-handed rotation has det +1")
        self._note(errors, path, lines)
        off = errors > ROUNDING_ERROR
        T[off, :3, :3] = nearest_rotation(T[off, :3, :3])
        T[:, 3] = [0.0, 0.0, 0.0, 1.0]
        return T[0] if single else T

    def pose(self, T: np.ndarray, path: str | Path, line: Optional[int] = None, what: str = "pose",
             hint: str = "") -> np.ndarray:
        """One 4x4 transform, as :meth:`poses`."""
        return self.poses(np.asarray(T).reshape(4, 4), path, None if line is None else [line], what, hint)

    def quaternions(self, q: np.ndarray, path: str | Path, lines: Optional[Sequence[int]] = None,
                    hint: str = "") -> np.ndarray:
        """(N, 4) quaternions (any component order) normalised (those off by more than
        ``ROUNDING_ERROR`` counted as repairs); DataError naming ``path`` (and ``lines[i]``) for
        one whose squared norm is not within the tolerance of 1."""
        q = np.array(q, dtype=np.float64).reshape(-1, 4)
        norm2 = (q * q).sum(axis=1)
        errors = np.abs(norm2 - 1.0)
        bad = np.flatnonzero(~(errors <= ROTATION_TOLERANCE))      # NaN too
        if len(bad):
            i = int(bad[0])
            raise DataError(path, f"not a rotation: the quaternion {' '.join(f'{v:g}' for v in q[i])} has "
                                  f"|q|^2 = {norm2[i]:.4g} (within {ROTATION_TOLERANCE:g} of 1 it is "
                                  f"normalised; are the columns in the right order?){hint}",
                            line=None if lines is None else lines[i])
        self._note(errors, path, lines)
        return q / np.sqrt(norm2)[:, None]

    def report(self) -> None:
        """Log (once) how many rotations were repaired beyond text rounding."""
        if self.repaired:
            log.info("%s: re-orthonormalised %d of %d rotations read (largest error %.1e, max |R^T R - I| "
                     "or |q^2 - 1|, at %s); errors up to %g are repaired", self.name, self.repaired,
                     self.checked, self.largest, self.largest_at, ROTATION_TOLERANCE)


def interpolate_poses(query_ns: np.ndarray, times_ns: np.ndarray, poses_n44: np.ndarray,
                      max_gap_ns: int) -> list[Optional[np.ndarray]]:
    """Poses at ``query_ns`` from a time series (sorted ``times_ns``): linear position and slerp.

    None where a query lies outside ``[times_ns[0], times_ns[-1]]`` or its bracketing samples
    are more than ``max_gap_ns`` apart.
    """
    from scipy.spatial.transform import Rotation

    out: list[Optional[np.ndarray]] = [None] * len(query_ns)
    if len(times_ns) == 0:
        return out
    query_ns = np.asarray(query_ns, np.int64)
    hi = np.searchsorted(times_ns, query_ns, side="left")        # first sample >= query
    exact = (hi < len(times_ns)) & (times_ns[np.minimum(hi, len(times_ns) - 1)] == query_ns)
    inside = (hi > 0) & (hi < len(times_ns))
    for i in np.flatnonzero(exact):
        out[i] = poses_n44[hi[i]].copy()
    todo = np.flatnonzero(inside & ~exact)
    if len(todo) == 0:
        return out
    a, b = hi[todo] - 1, hi[todo]
    gap = times_ns[b] - times_ns[a]
    ok = gap <= max_gap_ns
    todo, a, b, gap = todo[ok], a[ok], b[ok], gap[ok]
    if len(todo) == 0:
        return out
    alpha = (query_ns[todo] - times_ns[a]) / gap
    Ra = Rotation.from_matrix(poses_n44[a, :3, :3])
    Rb = Rotation.from_matrix(poses_n44[b, :3, :3])
    R = Ra * Rotation.from_rotvec((Ra.inv() * Rb).as_rotvec() * alpha[:, None])
    t = poses_n44[a, :3, 3] + alpha[:, None] * (poses_n44[b, :3, 3] - poses_n44[a, :3, 3])
    mats = R.as_matrix()
    for k, i in enumerate(todo):
        pose = np.eye(4)
        pose[:3, :3] = mats[k]
        pose[:3, 3] = t[k]
        out[i] = pose
    return out


def read_pose_table(path: Path, skips: SkipCounter, unit: str, quat_columns: list[int],
                    delimiter: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pose rows ``t x y z`` + four quaternion columns -> (timestamps_ns (N,), poses (N, 4, 4)).

    ``unit`` is the timestamp unit ("s" or "ns"); ``quat_columns`` are the positions of
    ``qx qy qz qw`` among the seven values after the timestamp. Non-finite rows and rows that
    do not advance in time are skipped and counted.
    """
    table = read_table(path, 8, skips, delimiter=delimiter)
    times = table.times_ns(0, unit)
    values = table.floats(range(1, 8))
    keep = finite_rows(values, table, skips)
    table, times, values = table.subset(keep), times[keep], values[keep]
    keep = increasing(times, table, skips)
    times, values, lines = times[keep], values[keep], [table.lines[i] for i in np.flatnonzero(keep)]
    check = RotationCheck(str(path))
    quaternions = check.quaternions(values[:, quat_columns], path, lines)
    check.report()
    return times, poses_from_tq(values[:, :3], quaternions)


def read_tum_trajectory(path: Path, skips: SkipCounter) -> tuple[np.ndarray, np.ndarray]:
    """TUM-format poses ``t[s] tx ty tz qx qy qz qw`` -> (timestamps_ns (N,), poses (N, 4, 4))."""
    return read_pose_table(path, skips, "s", [3, 4, 5, 6])


def read_timestamped_files(path: Path, skips: SkipCounter) -> tuple[np.ndarray, list[str], Table]:
    """TUM-style ``timestamp[s] filename`` index -> (timestamps_ns, filenames, table)."""
    table = read_table(path, 2, skips)
    times = table.times_ns(0, "s")
    keep = increasing(times, table, skips)
    table = table.subset(keep)
    return times[keep], [row[1] for row in table.rows], table


def nearest_within(query_ns: np.ndarray, times_ns: np.ndarray, tolerance_ns: int) -> np.ndarray:
    """Index into sorted ``times_ns`` of the sample nearest each query, -1 beyond ``tolerance_ns``."""
    out = np.full(len(query_ns), -1, np.int64)
    if len(times_ns) == 0:
        return out
    hi = np.clip(np.searchsorted(times_ns, query_ns), 1, max(1, len(times_ns) - 1))
    lo = hi - 1
    hi = np.minimum(hi, len(times_ns) - 1)
    pick = np.where(np.abs(times_ns[hi] - query_ns) < np.abs(times_ns[lo] - query_ns), hi, lo)
    ok = np.abs(times_ns[pick] - query_ns) <= tolerance_ns
    out[ok] = pick[ok]
    return out


# ----------------------------------------------------------------------------- IMU

@dataclass(frozen=True)
class ImuStream:
    """All IMU samples of a dataset: ``timestamps_ns`` (N,) int64, ``gyro`` and ``accel`` (N, 3)."""

    timestamps_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray

    def __len__(self) -> int:
        return int(self.timestamps_ns.shape[0])

    @property
    def rate_hz(self) -> float:
        """Median sample rate."""
        if len(self) < 2:
            return 0.0
        return float(1e9 / np.median(np.diff(self.timestamps_ns)))

    def between(self, after_ns: int, until_ns: int) -> tuple[ImuSample, ...]:
        """Samples with ``after_ns < t <= until_ns``."""
        i0 = int(np.searchsorted(self.timestamps_ns, after_ns, side="right"))
        i1 = int(np.searchsorted(self.timestamps_ns, until_ns, side="right"))
        return tuple(ImuSample(int(self.timestamps_ns[i]), self.gyro[i].copy(), self.accel[i].copy())
                     for i in range(i0, i1))


def imu_from_table(table: Table, time_unit: str, gyro_cols: Sequence[int], accel_cols: Sequence[int],
                   skips: SkipCounter) -> ImuStream:
    """An :class:`ImuStream` from table columns, with NaN/inf rows and repeats dropped."""
    times = table.times_ns(0, time_unit)
    values = table.floats(list(gyro_cols) + list(accel_cols))
    keep = finite_rows(values, table, skips)
    table, times, values = table.subset(keep), times[keep], values[keep]
    keep = increasing(times, table, skips)
    times, values = times[keep], values[keep]
    return ImuStream(times, values[:, :3].copy(), values[:, 3:6].copy())


# ----------------------------------------------------------------------------- images

def read_image(path: Path) -> Optional[np.ndarray]:
    """An 8-bit image as HxW gray or HxWx3 RGB; None when missing or unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    if image.dtype != np.uint8:
        raise DataError(path, f"expected an 8-bit image, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    elif image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    return np.ascontiguousarray(image)


def image_size(paths: Sequence[Path]) -> tuple[int, int]:
    """(height, width) of the first readable image among the first 20 of ``paths``."""
    for path in paths[:20]:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is not None:
            return int(image.shape[0]), int(image.shape[1])
    raise DataError(paths[0] if paths else "<no images>", "none of the first images can be read")


def read_depth(path: Path, metres_per_unit: float, invalid: Optional[int] = None) -> Optional[np.ndarray]:
    """A 16-bit depth PNG as HxW float32 metres (0 = invalid); None when missing or unreadable.

    ``invalid``: a raw value that also means "no depth" (7-Scenes uses 65535).
    """
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        return None
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(path, f"expected a single-channel 16-bit depth PNG, got {raw.dtype} "
                              f"with shape {raw.shape}")
    depth = raw.astype(np.float32) * np.float32(metres_per_unit)
    if invalid is not None:
        depth[raw == invalid] = 0.0
    return depth


def check_depth_units(depth_m: np.ndarray, path: Path, unit: str) -> None:
    """DataError when the median valid depth is outside :data:`DEPTH_MEDIAN_RANGE_M`."""
    valid = depth_m[depth_m > 0]
    if valid.size < 0.01 * depth_m.size:
        return
    median = float(np.median(valid))
    lo, hi = DEPTH_MEDIAN_RANGE_M
    if not lo <= median <= hi:
        raise DataError(path, f"median depth {median:.3f} m (read as {unit}) is implausible for an "
                              f"indoor scene (expected {lo}-{hi} m); the file is probably in other "
                              f"units (millimetres vs TUM's 1/5000 m); set check_depth_units=false "
                              f"if the scene really is that deep")


def first_depth_check(paths: Sequence[Optional[Path]], metres_per_unit: float, unit: str,
                      invalid: Optional[int] = None) -> None:
    """Run :func:`check_depth_units` on the first readable depth map of ``paths``."""
    for path in paths[:20]:
        if path is None:
            continue
        depth = read_depth(path, metres_per_unit, invalid)
        if depth is not None:
            check_depth_units(depth, path, unit)
            return


def read_points_ply(path: Path, sample_mesh: bool = True, spacing_m: float = 0.01,
                    max_points: int = 2_000_000) -> np.ndarray:
    """(N, 3) float64 ground-truth points of a PLY.

    A point cloud gives its points. A triangle mesh gives points sampled uniformly on its
    surface (about one per ``spacing_m``^2, deterministic) when ``sample_mesh``, else its
    vertices (ScanNet's dense meshes, as the TransformerFusion protocol uses them).
    """
    from smapkit.core.o3d import open3d

    o3d = open3d()
    require_file(path, "ground-truth PLY")
    if _ply_face_count(path) > 0:
        mesh = o3d.io.read_triangle_mesh(str(path))
        if not sample_mesh:
            return np.asarray(mesh.vertices, np.float64).copy()
        return sample_mesh_points(np.asarray(mesh.vertices), np.asarray(mesh.triangles), spacing_m,
                                  max_points)
    points = np.asarray(o3d.io.read_point_cloud(str(path)).points, np.float64)
    if len(points) == 0:
        raise DataError(path, "ground-truth PLY holds no points or triangles (or is unreadable)")
    return points


def _ply_face_count(path: Path) -> int:
    """Number of faces a PLY header declares (0 for a point cloud)."""
    with open(path, "rb") as f:
        header = f.read(4096).split(b"end_header")[0].decode("ascii", errors="replace")
    if not header.startswith("ply"):
        raise DataError(path, "not a PLY file")
    for line in header.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element" and parts[1] == "face":
            return int(parts[2])
    return 0


def sample_mesh_points(vertices: np.ndarray, triangles: np.ndarray, spacing_m: float,
                       max_points: int, seed: int = 0) -> np.ndarray:
    """Points sampled uniformly (by area) on a triangle mesh, (N, 3) float64."""
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(triangles, np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n = int(min(max_points, max(len(v), np.ceil(area.sum() / spacing_m**2))))
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.einsum("nk,nkd->nd", w, tri[pick])


class Undistorter:
    """Radial-tangential (or equidistant) undistortion to the same K, maps built once.

    Keeping K means the undistorted image shows the raw image's central part; for barrel
    distortion (EuRoC: k1 = -0.28) every output pixel maps inside the raw image, so no black
    borders appear.
    """

    def __init__(self, camera: PinholeCamera, model: str = "radial-tangential") -> None:
        size = (camera.width, camera.height)
        d = np.array(camera.distortion, np.float64)
        if model == "equidistant":
            self.map_x, self.map_y = cv2.fisheye.initUndistortRectifyMap(
                camera.K, d[:4], np.eye(3), camera.K, size, cv2.CV_32FC1)
        else:
            self.map_x, self.map_y = cv2.initUndistortRectifyMap(camera.K, d, None, camera.K, size,
                                                                 cv2.CV_32FC1)
        self.camera = camera.undistorted()

    def image(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        """Nearest-neighbour remap, so no depth is blended across edges."""
        return cv2.remap(depth, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)


class DepthToColour:
    """Resamples depth maps of a separate depth camera into the colour camera at the same pose.

    For sensors whose depth comes from a second camera to which the dataset gives the colour
    camera's pose (7-Scenes' Kinect, a folder with ``K_depth.txt``): the two differ only in
    intrinsics and size, so the depth on a colour pixel's ray is that of the depth pixel
    ``u_d = fx_d (u - cx) / fx + cx_d`` (``v`` alike), and z is the same in both cameras (one
    centre, one optical axis). Nearest neighbour, so no depth is blended across edges; colour
    pixels outside the depth camera's view get 0. Both cameras must be undistorted.
    """

    def __init__(self, depth_camera: PinholeCamera, colour_camera: PinholeCamera) -> None:
        d, c = depth_camera, colour_camera
        u = np.floor((np.arange(c.width) - c.cx) * d.fx / c.fx + d.cx + 0.5).astype(np.int64)
        v = np.floor((np.arange(c.height) - c.cy) * d.fy / c.fy + d.cy + 0.5).astype(np.int64)
        self._u_out, self._v_out = (u < 0) | (u >= d.width), (v < 0) | (v >= d.height)
        self._u, self._v = np.clip(u, 0, d.width - 1), np.clip(v, 0, d.height - 1)
        self.depth_camera, self.colour_camera = depth_camera, colour_camera

    def __call__(self, depth: np.ndarray) -> np.ndarray:
        out = depth[np.ix_(self._v, self._u)]
        out[self._v_out] = 0
        out[:, self._u_out] = 0
        return out


# ----------------------------------------------------------------------------- the stream

@dataclass
class FrameRecord:
    """What a loader knows about one frame before it is loaded."""

    timestamp_ns: int
    image_path: Path
    depth_path: Optional[Path] = None
    gt_world_T_cam: Optional[np.ndarray] = None


class RecordDataset(Dataset):
    """A dataset given as frame records; subclasses fill the attributes in ``__init__``.

    Attributes a subclass sets: ``_rig``, ``_records`` (already selected by start/stride/
    max_frames), ``skips``, and optionally ``imu`` (:class:`ImuStream`), ``undistorter``,
    ``depth_scale`` (metres per unit), ``depth_invalid``, ``depth_max_m``, ``undistort_depth``
    (False when the depth maps already lie on the undistorted image grid), ``depth_camera``
    (the undistorted camera the depth maps were taken with when it is not the colour one:
    they are resampled into it with :class:`DepthToColour`).
    Override :meth:`_load` for anything unusual (resizing, registration).
    """

    name = "dataset"

    def _init_stream(self, rig: SensorRig, records: list[FrameRecord], skips: SkipCounter, *,
                     imu: Optional[ImuStream] = None, undistorter: Optional[Undistorter] = None,
                     depth_scale: float = 1e-3, depth_invalid: Optional[int] = None,
                     depth_max_m: Optional[float] = None, undistort_depth: bool = True,
                     depth_camera: Optional[PinholeCamera] = None) -> None:
        self._rig = rig
        self._depth_camera = depth_camera if depth_camera is not None else rig.camera
        self._to_colour = (DepthToColour(self._depth_camera, rig.camera)
                           if self._depth_camera != rig.camera else None)
        self._records = records
        self.skips = skips
        self.imu = imu
        self.undistorter = undistorter
        self.depth_scale = depth_scale
        self.depth_invalid = depth_invalid
        self.depth_max_m = depth_max_m
        self.undistort_depth = undistort_depth
        self._unreadable: set[Path] = set()

    @property
    def rig(self) -> SensorRig:
        return self._rig

    @property
    def depth_camera(self) -> PinholeCamera:
        """The camera the depth maps were taken with (``rig.camera`` unless the loader says
        otherwise); frames carry their depth resampled into ``rig.camera``."""
        return getattr(self, "_depth_camera", self._rig.camera)

    @property
    def records(self) -> list[FrameRecord]:
        """The selected frames' records (timestamps, files, ground-truth poses)."""
        return self._records

    def __len__(self) -> int:
        return len(self._records)

    @property
    def skipped(self) -> dict[str, int]:
        return dict(self.skips.counts)

    def groundtruth_trajectory(self) -> tuple[np.ndarray, np.ndarray] | None:
        have = [r for r in self._records if r.gt_world_T_cam is not None]
        if not have:
            return None
        return (np.array([r.timestamp_ns for r in have], np.int64),
                np.stack([r.gt_world_T_cam for r in have]))

    def _check_size(self, array: np.ndarray, path: Path, what: str,
                    camera: Optional[PinholeCamera] = None) -> None:
        cam = camera if camera is not None else self._rig.camera
        if array.shape[:2] != (cam.height, cam.width):
            raise DataError(path, f"{what} is {array.shape[1]}x{array.shape[0]} but the calibration "
                                  f"says {cam.width}x{cam.height}")

    def _load(self, record: FrameRecord) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """(image, depth) of one record, undistorted; image None when unreadable."""
        image = read_image(record.image_path)
        if image is None:
            return None, None
        self._check_size(image, record.image_path, "image")
        depth = None
        if record.depth_path is not None:
            depth = read_depth(record.depth_path, self.depth_scale, self.depth_invalid)
            if depth is None and record.depth_path not in self._unreadable:
                self._unreadable.add(record.depth_path)
                self.skips.add("unreadable depth map (frame kept without depth)", record.depth_path)
            elif depth is not None:
                self._check_size(depth, record.depth_path, "depth map", self.depth_camera)
        to_colour = getattr(self, "_to_colour", None)
        if self.undistorter is not None:
            image = self.undistorter.image(image)
            if depth is not None and self.undistort_depth and to_colour is None:
                depth = self.undistorter.depth(depth)
        if depth is not None and to_colour is not None:
            depth = to_colour(depth)
        return image, depth

    def load_record(self, record: FrameRecord) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """(image, depth) of one of :attr:`records`, as iteration yields them (random access,
        used by the training app); image None when unreadable."""
        image, depth = self._load(record)
        if image is not None and depth is not None and self.depth_max_m is not None:
            depth = np.where(depth <= self.depth_max_m, depth, np.float32(0)).astype(np.float32)
        return image, depth

    def __iter__(self) -> Iterator[Frame]:
        camera = self._rig.camera
        index = 0
        prev_ns: Optional[int] = None
        for record in self._records:
            image, depth = self._load(record)
            if image is None:
                if record.image_path not in self._unreadable:   # count once over repeated passes
                    self._unreadable.add(record.image_path)
                    self.skips.add("unreadable image (frame skipped)", record.image_path)
                continue
            if depth is not None and self.depth_max_m is not None:
                depth = np.where(depth <= self.depth_max_m, depth, np.float32(0)).astype(np.float32)
            imu = self.imu.between(prev_ns, record.timestamp_ns) if (self.imu is not None and
                                                                      prev_ns is not None) else ()
            yield Frame(index=index, timestamp_ns=int(record.timestamp_ns), image=image, camera=camera,
                        imu=imu, gt_world_T_cam=None if record.gt_world_T_cam is None
                        else record.gt_world_T_cam.copy(), gt_depth=depth)
            prev_ns = record.timestamp_ns
            index += 1


def existing_images(records: list[FrameRecord], skips: SkipCounter) -> list[FrameRecord]:
    """``records`` whose image file exists; the others are counted as skipped."""
    kept = [r for r in records if r.image_path.is_file()]
    missing = [r for r in records if not r.image_path.is_file()]
    if missing:
        skips.add("image listed but missing (frame skipped)", missing[0].image_path, len(missing))
    return kept


def drop_missing_depth(records: list[FrameRecord], skips: SkipCounter) -> None:
    """Clear depth paths whose file is missing (counted)."""
    missing = [r for r in records if r.depth_path is not None and not r.depth_path.is_file()]
    if missing:
        skips.add("depth map missing (frame kept without depth)", missing[0].depth_path, len(missing))
        for r in missing:
            r.depth_path = None
