"""Poses read from files: interpolation to frame times, and rotations repaired or refused."""
import logging

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from smapkit.datasets.poses import ROTATION_TOLERANCE, RotationCheck, interpolate_poses
from smapkit.core.errors import DataError


def test_interpolate_poses_linear_and_slerp_with_gaps():
    times = np.array([0, 100, 1000], np.int64)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[1, :3, :3] = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix()
    poses[1, :3, 3] = [1.0, 2.0, 0.0]
    out = interpolate_poses(np.array([-1, 0, 25, 100, 500, 1000, 1001]), times, poses, max_gap_ns=200)
    assert out[0] is None and out[6] is None                 # outside coverage
    assert out[4] is None                                    # across a gap of 900 > 200
    np.testing.assert_allclose(out[1], poses[0])
    np.testing.assert_allclose(out[3], poses[1])
    np.testing.assert_allclose(out[5], poses[2])
    np.testing.assert_allclose(out[2][:3, 3], [0.25, 0.5, 0.0])
    angle = Rotation.from_matrix(out[2][:3, :3]).as_rotvec()
    np.testing.assert_allclose(angle, [0, 0, np.pi / 8], atol=1e-12)


def _off_by(error: float) -> np.ndarray:
    """A pose whose rotation is ``error`` off orthonormal (max |R^T R - I|), det > 1."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.2, -0.4, 1.0]).as_matrix() @ np.diag([np.sqrt(1 + error), 1.0, 1.0])
    T[:3, 3] = [1.0, 2.0, 3.0]
    return T


def test_rotation_check_repairs_within_the_tolerance_and_reports_once(tmp_path, caplog):
    from smapkit.mapping.policy import is_rigid

    check = RotationCheck("my dataset")
    near = _off_by(3.8e-4)                                          # 7-Scenes redkitchen's worst
    fixed = check.poses(np.stack([near, _off_by(0.0), _off_by(0.9 * ROTATION_TOLERANCE)]), tmp_path / "p.txt",
                        lines=[3, 4, 5])
    assert all(is_rigid(T, atol=1e-9) for T in fixed)
    np.testing.assert_allclose(fixed[0], near, atol=2e-4)           # moved by about half the error
    np.testing.assert_array_equal(fixed[1], _off_by(0.0))           # a rigid pose is kept as read
    with caplog.at_level(logging.INFO, logger="smapkit.datasets"):
        check.report()
    notes = [r.getMessage() for r in caplog.records]
    assert len(notes) == 1 and "my dataset: re-orthonormalised 2 of 3 rotations" in notes[0]
    assert "9.0e-03" in notes[0] and "p.txt:5" in notes[0]
    caplog.clear()
    RotationCheck("nothing to say").report()
    assert caplog.records == []


@pytest.mark.parametrize("how, problem", [("scaled", "off orthonormal"), ("beyond", "off orthonormal"),
                                          ("reflection", "reflection"), ("last row", "last row"),
                                          ("nan", "inf / NaN")])
def test_rotation_check_refuses_what_is_far_from_rigid(tmp_path, how, problem):
    T = _off_by(0.0)
    if how == "scaled":
        T[:3, :3] *= 1.1
    elif how == "beyond":
        T = _off_by(1.1 * ROTATION_TOLERANCE)
    elif how == "reflection":
        T[:3, :3] = -T[:3, :3]
    elif how == "last row":
        T[3, 0] = 0.1
    else:
        T[0, 0] = np.nan
    with pytest.raises(DataError, match=rf"p.txt:7: not a rigid T_BS: .*{problem}") as err:
        RotationCheck("x").poses(np.stack([_off_by(0.0), T]), tmp_path / "p.txt", lines=[6, 7], what="T_BS")
    assert "\n" not in str(err.value)


def test_rotation_check_quaternions(tmp_path):
    check = RotationCheck("q")
    q = np.array([[0.0, 0.0, 0.0, 1.0002], [0.1, 0.2, 0.3, 0.927]])
    unit = check.quaternions(q, tmp_path / "gt.txt", [2, 3])
    np.testing.assert_allclose(np.linalg.norm(unit, axis=1), 1.0)
    np.testing.assert_allclose(unit[0], [0, 0, 0, 1])
    for bad in ([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0], [0.0, 0.0, np.nan, 1.0]):
        with pytest.raises(DataError, match=r"gt.txt:3: not a rotation: the quaternion"):
            check.quaternions(np.array([[0.0, 0.0, 0.0, 1.0], bad]), tmp_path / "gt.txt", [2, 3])
