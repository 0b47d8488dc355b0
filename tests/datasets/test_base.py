"""Shared loader helpers: tables, timestamps, interpolation, IMU slicing, depth units, configs."""
import logging
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from smapkit.datasets import base
from smapkit.datasets.base import (ROTATION_TOLERANCE, DatasetConfig, DepthToColour, ImuStream,
                                   RotationCheck, SkipCounter, Table, as_config, check_depth_units,
                                   dataset_root, increasing, interpolate_poses, nearest_within,
                                   read_table, select_frames)
from smapkit.core.errors import DataError, SmapkitError

LOADERS = ["euroc", "tum", "scannet", "sevenscenes", "eth3d", "folder", "synthetic"]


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


def test_skip_counter_warns_once_per_reason(caplog):
    skips = SkipCounter("ds")
    with caplog.at_level(logging.WARNING, logger="smapkit.datasets"):
        for i in range(5):
            skips.add("bad row", f"f:{i}")
        skips.add("other", "g", 3)
    assert skips.counts == {"bad row": 5, "other": 3}
    assert caplog.text.count("bad row") == 1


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


def test_nearest_within_tolerance():
    times = np.array([0, 10, 20, 30], np.int64)
    idx = nearest_within(np.array([-3, 4, 6, 29, 45]), times, tolerance_ns=5)
    assert idx.tolist() == [0, 0, 1, 3, -1]


def test_imu_between_is_half_open():
    ts = np.arange(0, 100, 10, dtype=np.int64)
    imu = ImuStream(ts, np.zeros((10, 3)), np.ones((10, 3)))
    got = [s.timestamp_ns for s in imu.between(20, 50)]
    assert got == [30, 40, 50]
    assert imu.rate_hz == pytest.approx(1e8)


def test_depth_units_check():
    depth = np.full((20, 20), 2.0, np.float32)
    check_depth_units(depth, Path("d.png"), "millimetres")
    with pytest.raises(DataError, match="implausible"):
        check_depth_units(depth * 10, Path("d.png"), "millimetres")          # 20 m median
    with pytest.raises(DataError, match="implausible"):
        check_depth_units(depth / 40, Path("d.png"), "1/5000 m")             # 5 cm median
    check_depth_units(np.zeros((20, 20), np.float32), Path("d.png"), "mm")   # nothing valid: no verdict


def test_select_frames_and_bad_selection():
    cfg = DatasetConfig(path="x", start=2, stride=3, max_frames=2)
    assert select_frames(list(range(20)), cfg) == [2, 5]
    with pytest.raises(SmapkitError):
        select_frames([1], DatasetConfig(path="x", stride=0))


def test_missing_path_says_what_layout_is_expected(tmp_path):
    with pytest.raises(DataError, match="expected layout: images/"):
        dataset_root(DatasetConfig(path=str(tmp_path / "nope")), "images/ and K.txt")
    with pytest.raises(DataError, match="no dataset path"):
        dataset_root(DatasetConfig(), "images/")


@pytest.mark.parametrize("module", LOADERS)
def test_every_loader_spec_is_a_structured_config(module):
    mod = __import__(f"smapkit.datasets.{module}", fromlist=["SPEC"])
    spec = mod.SPEC
    cfg = OmegaConf.structured(spec.config)                  # Hydra-compatible field types
    assert "start" in cfg and "stride" in cfg and "max_frames" in cfg
    assert spec.description and "\n" not in spec.description
    assert callable(spec.target)
    # a DictConfig converts back to the dataclass the loader expects
    assert isinstance(as_config(cfg, spec.config), spec.config)


def test_entry_points_name_every_loader():
    from smapkit.core.registry import Registry

    specs = Registry().specs("dataset")
    assert {"synthetic", "euroc", "tum", "scannet", "7scenes", "eth3d", "folder"} <= set(specs)
    assert specs["7scenes"].config.__name__ == "SevenScenesConfig"
    configs = [s.config for s in specs.values()]
    assert len(set(configs)) == len(configs)                 # each config type picks one plugin


def test_undistorter_keeps_K_and_maps_inside_for_barrel_distortion():
    from smapkit.core.types import PinholeCamera

    cam = PinholeCamera(752, 480, 458.654, 457.296, 367.215, 248.375,
                        (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05))
    und = base.Undistorter(cam)
    assert und.camera.K.tolist() == cam.K.tolist() and und.camera.distortion == ()
    assert (und.map_x >= 0).all() and (und.map_x <= 751).all()
    assert (und.map_y >= 0).all() and (und.map_y <= 479).all()
    assert abs(und.map_x[240, 376] - 376) < 1.0            # centre barely moves
    assert abs(und.map_x[240, 0] - 0) > 20                  # edges move inwards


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


def test_depth_to_colour_is_an_intrinsics_remap():
    from smapkit.core.types import PinholeCamera

    colour = PinholeCamera(64, 48, 50.0, 50.0, 31.5, 23.5)
    same = DepthToColour(colour, colour)
    depth = np.random.default_rng(0).random((48, 64)).astype(np.float32)
    np.testing.assert_array_equal(same(depth), depth)               # identical cameras: unchanged
    half = PinholeCamera(32, 24, 25.0, 25.0, 15.5, 11.5)            # the same view at half the size
    up = DepthToColour(half, colour)(depth[::2, ::2].copy())
    assert up.shape == (48, 64) and (up > 0).all()
    narrow = PinholeCamera(64, 48, 60.0, 60.0, 31.5, 23.5)          # narrower view: colour border empty
    out = DepthToColour(narrow, colour)(np.ones((48, 64), np.float32))
    assert (out[:, 0] == 0).all() and (out[24, 10:54] == 1).all()
