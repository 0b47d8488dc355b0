"""Text tables of the loaders: ``#``-commented rows, numbers and exact timestamps read with
file:line errors, the bad-row policy of :mod:`smapkit.datasets.base` (a truncated last row,
repeated timestamps and NaN / inf rows skipped and counted; decreasing timestamps refused),
whole-file matrices, and timestamp association.
"""
from __future__ import annotations

from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Sequence

import numpy as np

from smapkit.core.errors import DataError
from smapkit.datasets.base import SkipCounter, require_file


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
