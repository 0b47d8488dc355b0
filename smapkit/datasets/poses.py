"""Poses read from files: quaternions to matrices, the repair or refusal of rotations off
orthonormal (:class:`RotationCheck`), interpolation of a pose time series to frame times, and
pose tables (TUM and EuRoC style).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from smapkit.core.errors import DataError
from smapkit.datasets.base import SkipCounter, log
from smapkit.datasets.tables import finite_rows, increasing, read_table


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

