"""Text tables: comments and a truncated last row, file:line errors, exact timestamps, time order, association."""
import logging
from pathlib import Path

import numpy as np
import pytest

from smapkit.datasets.base import SkipCounter
from smapkit.datasets.tables import Table, increasing, nearest_within, read_table
from smapkit.core.errors import DataError


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_read_table_skips_comments_and_a_truncated_last_row(tmp_path, caplog):
    path = _write(tmp_path / "t.csv", "#t,a,b\n1,2,3\n\n2,3,4\n3,4\n")
    skips = SkipCounter("test")
    with caplog.at_level(logging.WARNING, logger="smapkit.datasets"):
        table = read_table(path, 3, skips, delimiter=",")
    assert table.rows == [["1", "2", "3"], ["2", "3", "4"]]
    assert table.lines == [2, 4]
    assert skips.counts == {"truncated last row of t.csv": 1}
    assert "t.csv:5" in caplog.text


def test_read_table_truncated_middle_row_names_the_line(tmp_path):
    path = _write(tmp_path / "t.csv", "1,2,3\n2,,4\n3,4,5\n")
    with pytest.raises(DataError) as err:
        read_table(path, 3, SkipCounter("test"), delimiter=",")
    assert err.value.line == 2 and err.value.path == path


def test_table_floats_names_the_line_of_a_non_number(tmp_path):
    path = _write(tmp_path / "t.txt", "1 2 3\n2 x 4\n")
    table = read_table(path, 3, SkipCounter("test"))
    with pytest.raises(DataError, match="t.txt:2"):
        table.floats((1, 2))


def test_timestamps_are_parsed_exactly():
    table = Table(Path("x"), [1, 2], [["1403715273262142976"], ["1403715274312143104.0000000000"]])
    assert table.times_ns(0, "ns").tolist() == [1403715273262142976, 1403715274312143104]
    seconds = Table(Path("x"), [1, 2], [["1305031102.175304"], ["1305031102.2"]])
    assert seconds.times_ns(0, "s").tolist() == [1305031102175304000, 1305031102200000000]
    with pytest.raises(DataError, match="x:2"):
        Table(Path("x"), [1, 2], [["1"], ["nan"]]).times_ns(0, "s")


def test_decreasing_timestamp_is_an_error_a_repeat_is_skipped():
    table = Table(Path("imu.csv"), [2, 3, 4, 5], [[""]] * 4)
    skips = SkipCounter("test")
    keep = increasing(np.array([10, 20, 20, 30]), table, skips)
    assert keep.tolist() == [True, True, False, True]
    assert skips.counts == {"repeated timestamp in imu.csv": 1}
    with pytest.raises(DataError) as err:
        increasing(np.array([10, 20, 15, 30]), table, skips)
    assert err.value.line == 4


def test_nearest_within_tolerance():
    times = np.array([0, 10, 20, 30], np.int64)
    idx = nearest_within(np.array([-3, 4, 6, 29, 45]), times, tolerance_ns=5)
    assert idx.tolist() == [0, 0, 1, 3, -1]
