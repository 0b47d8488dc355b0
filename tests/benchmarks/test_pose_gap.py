"""benchmarks/pose_gap.py: the pose error at fusion it reports (no runs here)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from smapkit.core.geometry import make_pose, so3_exp


def test_pose_errors_are_the_position_and_angle_between_the_poses(load_script):
    pose_gap = load_script("pose_gap")
    truth = [make_pose(np.eye(3), [0.0, 0.0, 0.0]), make_pose(so3_exp([0.0, 0.0, 0.3]), [1.0, 2.0, 0.0])]
    off = [truth[0] @ make_pose(np.eye(3), [0.03, 0.0, 0.04]), truth[1] @ make_pose(so3_exp([np.deg2rad(2.0), 0, 0]), [0, 0, 0])]
    records = [SimpleNamespace(world_T_cam=T, i=i) for i, T in enumerate(off)]
    errors = pose_gap.pose_errors(records, lambda r: truth[r.i])
    assert errors[:, 0] == pytest.approx([0.05, 0.0], abs=1e-9)
    assert errors[:, 1] == pytest.approx([0.0, 2.0], abs=1e-6)
