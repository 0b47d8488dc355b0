import logging

import numpy as np
import pytest

from smapkit.core.errors import DataError
from smapkit.core.geometry import make_pose, so3_exp
from smapkit.io.trajectory import read_euroc_trajectory, read_trajectory, read_tum_trajectory, write_tum_trajectory


def poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([make_pose(so3_exp(rng.normal(size=3)), rng.normal(size=3)) for _ in range(n)])


def test_tum_round_trip_keeps_nanoseconds(tmp_path):
    ts = np.array([1403715274312143104, 1403715274362142976, 1403715274412143000], np.int64)
    P = poses(3)
    path = tmp_path / "trajectory.txt"
    write_tum_trajectory(path, ts, P)
    first = path.read_text().splitlines()[1]
    assert first.startswith("1403715274.312143104 ")
    ts2, P2 = read_tum_trajectory(path)
    assert ts2.dtype == np.int64 and np.array_equal(ts2, ts)
    assert np.allclose(P2, P, atol=1e-8)
    assert np.array_equal(read_trajectory(path)[0], ts)
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was renamed


def test_tum_scientific_timestamps(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("1.403715529112143517e+09 0 0 0 0 0 0 1\n1.403715529212142944e+09 1 0 0 0 0 0 1\n")
    ts, P = read_tum_trajectory(path)
    assert ts.tolist() == [1403715529112143517, 1403715529212142944]
    assert np.allclose(P[1], make_pose(np.eye(3), [1, 0, 0]))


@pytest.mark.parametrize("text,line,words", [
    ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0\n", 2, "8 values"),
    ("1.0 0 0 0 0 0 0 1\n# c\n0.5 0 0 0 0 0 0 1\n", 3, "backwards"),
    ("1.0 0 0 nan 0 0 0 1\n", 1, "finite"),
    ("1.0 0 0 0 0 0 0 0\n", 1, "zero norm"),
    ("abc 0 0 0 0 0 0 1\n", 1, "not a number"),
])
def test_tum_errors_name_file_and_line(tmp_path, text, line, words):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(DataError, match=words) as e:
        read_tum_trajectory(path)
    assert e.value.line == line and e.value.path == path


def test_duplicate_timestamps_are_skipped_with_a_count(tmp_path, caplog):
    path = tmp_path / "dup.txt"
    path.write_text("1.0 0 0 0 0 0 0 1\n1.0 5 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n")
    with caplog.at_level(logging.WARNING):
        ts, P = read_tum_trajectory(path)
    assert len(ts) == 2 and P[0, 0, 3] == 0.0  # the first row of a timestamp is kept
    assert "skipped 1 row" in caplog.text and "line 2" in caplog.text
    with pytest.raises(DataError, match="no trajectory rows"):
        (tmp_path / "empty.txt").write_text("# nothing\n")
        read_tum_trajectory(tmp_path / "empty.txt")
    with pytest.raises(DataError, match="cannot read"):
        read_tum_trajectory(tmp_path / "missing.txt")


def test_euroc_csv(tmp_path):
    path = tmp_path / "data.csv"
    q_wxyz = np.array([0.5, 0.5, -0.5, 0.5])
    path.write_text("#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z, v_x\n"
                    f"1403715524922140000,1,2,3,{','.join(map(str, q_wxyz))},9\n"
                    "1403715524947140000.0000,1,2,3,1,0,0,0,9\n")
    ts, P = read_euroc_trajectory(path)
    assert ts.tolist() == [1403715524922140000, 1403715524947140000]
    from smapkit.core.geometry import quat_to_rotation
    assert np.allclose(P[0, :3, :3], quat_to_rotation(q_wxyz[[1, 2, 3, 0]]))
    assert np.allclose(P[0, :3, 3], [1, 2, 3]) and np.allclose(P[1, :3, :3], np.eye(3))
    assert np.array_equal(read_trajectory(path)[0], ts)  # sniffed by the commas
    path.write_text("1403715524922140000,1,2,3\n")
    with pytest.raises(DataError, match="at least 8") as e:
        read_euroc_trajectory(path)
    assert e.value.line == 1


def test_real_euroc_ground_truth(shared_data):
    ts, P = read_trajectory(shared_data / "trajectories" / "V102_groundtruth.csv")
    assert len(ts) == 16702 and ts[0] == 1403715524907143168
    assert np.allclose(P[0, :3, 3], [0.515356, 1.996773, 0.971104])
    assert np.allclose(np.linalg.det(P[:, :3, :3]), 1.0)
    ts, P = read_trajectory(shared_data / "euroc_v101_micro" / "V101_cam0_groundtruth.txt")
    assert len(ts) == 2871 and ts[0] == 1403715274312143104
