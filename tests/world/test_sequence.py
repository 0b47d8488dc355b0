import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from smapkit.world import sequence as seqmod
from smapkit.world.sequence import (MARKER, SequenceConfig, ensure_sequence, sequence_camera,
                                    sequence_name, write_sequence)

EUROC_DIST = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
CFG = SequenceConfig(scene_seed=2, trajectory_seed=1, difficulty="medium", duration_s=1.5,
                     width=128, height=96, distortion=EUROC_DIST)


def _yaml(path: Path) -> dict:
    return yaml.safe_load("\n".join(path.read_text().splitlines()[1:]))      # drop %YAML:1.0


def _csv(path: Path) -> tuple[str, np.ndarray]:
    lines = path.read_text().splitlines()
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return lines[0], rows


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    return ensure_sequence(CFG, tmp_path_factory.mktemp("cache"))


def test_layout_headers_and_counts(seq):
    mav = seq / "mav0"
    assert seq.name == sequence_name(CFG) and seq.parent.name == "world"
    assert (mav / "cam0" / "data.csv").read_text().splitlines()[0] == "#timestamp [ns],filename"
    cam_lines = (mav / "cam0" / "data.csv").read_text().splitlines()[1:]
    assert len(cam_lines) == 30                                      # 1.5 s at 20 Hz
    cam_ts = np.array([int(line.split(",")[0]) for line in cam_lines])
    assert all(line.split(",")[1] == f"{ts}.png" for line, ts in zip(cam_lines, cam_ts))
    assert cam_ts[0] > 10**18
    header, imu = _csv(mav / "imu0" / "data.csv")
    assert header == ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                      "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
    assert imu.shape == (301, 7)
    imu_ts = np.array([int(line.split(",")[0]) for line in (mav / "imu0" / "data.csv").read_text().splitlines()[1:]])
    assert np.all(np.diff(imu_ts) == 5_000_000)
    np.testing.assert_array_equal(cam_ts, imu_ts[::10][:30])           # every 10th IMU stamp
    header, gt = _csv(mav / "state_groundtruth_estimate0" / "data.csv")
    assert header.startswith("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x []")
    assert header.endswith("b_a_RS_S_z [m s^-2]") and len(header.split(",")) == 17
    assert gt.shape == (301, 17)
    np.testing.assert_allclose(np.linalg.norm(gt[:, 4:8], axis=1), 1.0, atol=1e-9)
    assert (mav / "depth0" / "data.csv").read_text().splitlines()[1:] == cam_lines
    for ts in cam_ts[[0, -1]]:
        img = cv2.imread(str(mav / "cam0" / "data" / f"{ts}.png"), cv2.IMREAD_UNCHANGED)
        assert img.shape == (96, 128, 3) and img.dtype == np.uint8 and img.std() > 5
        depth = cv2.imread(str(mav / "depth0" / "data" / f"{ts}.png"), cv2.IMREAD_UNCHANGED)
        assert depth.shape == (96, 128) and depth.dtype == np.uint16
        assert (depth > 0).mean() > 0.9 and 300 < np.median(depth[depth > 0]) < 10000   # millimetres


def test_sensor_yaml(seq):
    cam = _yaml(seq / "mav0" / "cam0" / "sensor.yaml")
    assert cam["sensor_type"] == "camera" and cam["camera_model"] == "pinhole"
    assert cam["resolution"] == [128, 96] and cam["rate_hz"] == 20
    assert cam["distortion_model"] == "radial-tangential"
    np.testing.assert_allclose(cam["distortion_coefficients"], EUROC_DIST)
    c = sequence_camera(CFG)
    np.testing.assert_allclose(cam["intrinsics"], [c.fx, c.fy, c.cx, c.cy], rtol=1e-8)
    T = np.array(cam["T_BS"]["data"]).reshape(cam["T_BS"]["rows"], cam["T_BS"]["cols"])
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-8)
    assert not np.allclose(T, np.eye(4), atol=1e-2)
    imu = _yaml(seq / "mav0" / "imu0" / "sensor.yaml")
    assert imu["rate_hz"] == 200 and imu["gyroscope_noise_density"] == pytest.approx(1.6968e-4)
    assert imu["accelerometer_random_walk"] == pytest.approx(3.0e-3)
    np.testing.assert_array_equal(np.array(imu["T_BS"]["data"]).reshape(4, 4), np.eye(4))
    depth = _yaml(seq / "mav0" / "depth0" / "sensor.yaml")
    assert depth["distortion_coefficients"] == [0, 0, 0, 0]
    np.testing.assert_allclose(depth["intrinsics"], cam["intrinsics"])


def test_groundtruth_matches_camera_and_depth(seq):
    """Depth0 is aligned with the undistorted cam0: re-render it from the GT pose and T_BS."""
    from smapkit.core.geometry import quat_to_rotation
    from smapkit.world.render import Renderer
    from smapkit.world.scene import generate_scene

    mav = seq / "mav0"
    _, gt = _csv(mav / "state_groundtruth_estimate0" / "data.csv")
    cam = _yaml(mav / "cam0" / "sensor.yaml")
    body_T_cam = np.array(cam["T_BS"]["data"]).reshape(4, 4)
    k = 150                                                          # frame 15 = IMU row 150
    world_T_body = np.eye(4)
    world_T_body[:3, :3] = quat_to_rotation(gt[k, [5, 6, 7, 4]])
    world_T_body[:3, 3] = gt[k, 1:4]
    ts = (mav / "cam0" / "data.csv").read_text().splitlines()[16].split(",")[0]
    depth = cv2.imread(str(mav / "depth0" / "data" / f"{ts}.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    ref = Renderer(generate_scene(seed=CFG.scene_seed, config=CFG.scene)).render_depth(
        sequence_camera(CFG).undistorted(), world_T_body @ body_T_cam)
    both = (depth > 0) & (ref > 0)
    assert both.mean() > 0.9
    assert np.median(np.abs(depth[both] - ref[both])) < 2e-3


def test_mesh_pointcloud_and_summary(seq):
    from smapkit.core.o3d import open3d
    o3d = open3d()
    mesh = o3d.io.read_triangle_mesh(str(seq / "mav0" / "mesh0" / "data.ply"))
    assert len(mesh.triangles) > 10 and mesh.has_vertex_colors()
    pc_path = seq / "mav0" / "pointcloud0" / "data.ply"
    pc = o3d.io.read_point_cloud(str(pc_path))
    assert len(pc.points) >= 1000 and pc.has_colors()
    assert pc_path.stat().st_size < 6_000_000
    lo, hi = mesh.get_min_bound(), mesh.get_max_bound()
    pts = np.asarray(pc.points)
    assert np.all(pts >= lo - 1e-3) and np.all(pts <= hi + 1e-3)
    summary = json.loads((seq / MARKER).read_text())
    assert summary["frames"] == 30 and summary["config"] == json.loads(json.dumps(dataclasses.asdict(CFG)))


def test_cache_hit_costs_nothing(seq, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("re-rendered a cached sequence")
    monkeypatch.setattr(seqmod, "write_sequence", boom)
    monkeypatch.setattr(seqmod, "Renderer", boom)
    assert ensure_sequence(CFG, seq.parent.parent) == seq
    other = dataclasses.replace(CFG, trajectory_seed=2)
    assert sequence_name(other) != sequence_name(CFG)


def test_whole_number_float_fields_name_the_same_sequence(seq, monkeypatch):
    """``fps=20`` (an int from a script) is the cached ``20.0`` sequence, not a new render."""
    monkeypatch.setattr(seqmod, "write_sequence", lambda *a, **k: pytest.fail("re-rendered a cached sequence"))
    as_ints = dataclasses.replace(CFG, fps=int(CFG.fps))
    assert isinstance(as_ints.fps, int) and as_ints.fps == CFG.fps
    assert sequence_name(as_ints) == sequence_name(CFG)
    assert ensure_sequence(as_ints, seq.parent.parent) == seq
    assert sequence_name(dataclasses.replace(CFG, duration_s=CFG.duration_s + 1)) != sequence_name(CFG)


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    real = seqmod.Renderer

    class Dying:
        def __init__(self, *a, **k):
            self.inner, self.calls = real(*a, **k), 0

        def render(self, *a, **k):
            self.calls += 1
            if self.calls == 3:
                raise KeyboardInterrupt
            return self.inner.render(*a, **k)

    monkeypatch.setattr(seqmod, "Renderer", Dying)
    cfg = dataclasses.replace(CFG, duration_s=0.5, distortion=())
    with pytest.raises(KeyboardInterrupt):
        ensure_sequence(cfg, tmp_path)
    assert list((tmp_path / "world").iterdir()) == []               # no half sequence, no temp dir
    stale = tmp_path / "world" / f".{sequence_name(cfg)}.tmp-999999999-deadbeef"   # a kill -9 leftover
    (stale / "mav0").mkdir(parents=True)
    monkeypatch.setattr(seqmod, "Renderer", real)
    path = ensure_sequence(cfg, tmp_path)
    assert (path / MARKER).is_file() and len(list((path / "mav0" / "cam0" / "data").iterdir())) == 10
    assert [p.name for p in (tmp_path / "world").iterdir()] == [path.name]


def test_gray_blur_and_bad_input(tmp_path):
    cfg = dataclasses.replace(CFG, duration_s=0.2, gray=True, motion_blur=True, distortion=(),
                              imu_noise=False)
    root = write_sequence(cfg, tmp_path / "g")
    files = sorted((root / "mav0" / "cam0" / "data").iterdir())
    img = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
    assert img.shape == (96, 128) and img.dtype == np.uint8
    _, gt = _csv(root / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    assert np.all(gt[:, 11:] == 0)                                   # noiseless: zero biases
    with pytest.raises(FileExistsError):
        write_sequence(cfg, root)
    with pytest.raises(ValueError, match="fps"):
        write_sequence(dataclasses.replace(cfg, fps=30.0), tmp_path / "bad")
    with pytest.raises(ValueError, match="distortion"):
        write_sequence(dataclasses.replace(cfg, distortion=(0.1, 0.0, 0.0, 0.0, 0.01)), tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def _renders(monkeypatch) -> list:
    """Counts the sequences written from now on."""
    calls, real = [], seqmod.write_sequence

    def counting(*a, **k):
        calls.append(a)
        return real(*a, **k)
    monkeypatch.setattr(seqmod, "write_sequence", counting)
    return calls


@pytest.mark.parametrize("damage", ["truncated_png", "missing_frame", "no_marker", "bad_marker", "short_csv"])
def test_a_damaged_cache_is_detected_and_rendered_again(damage, tmp_path, monkeypatch):
    cfg = dataclasses.replace(CFG, duration_s=0.25, width=64, height=48, distortion=())
    path = ensure_sequence(cfg, tmp_path)
    assert seqmod.verify_sequence(path) is None
    frames = sorted((path / "mav0" / "cam0" / "data").iterdir())
    victim = frames[2]
    good = victim.read_bytes()
    if damage == "truncated_png":        # a kill while copying, a full disk
        victim.write_bytes(good[: len(good) // 2])
    elif damage == "missing_frame":
        (path / "mav0" / "depth0" / "data" / victim.name).unlink()
    elif damage == "no_marker":          # half-written by an older writer: no marker yet
        (path / MARKER).unlink()
    elif damage == "bad_marker":
        (path / MARKER).write_text('{"format_version": ')
    else:
        csv = path / "mav0" / "imu0" / "data.csv"
        csv.write_text(csv.read_text()[:-40])
    assert seqmod.verify_sequence(path) is not None
    renders = _renders(monkeypatch)
    assert ensure_sequence(cfg, tmp_path) == path
    assert len(renders) == 1 and seqmod.verify_sequence(path) is None
    assert victim.read_bytes() == good                            # rendered again, identically
    assert ensure_sequence(cfg, tmp_path) == path and len(renders) == 1


def test_undistorted_points_distort_back_to_their_pixels():
    """The raw-image model is inverted to convergence (on OpenCV 4.x and 5.x alike)."""
    K = np.array([[458.6, 0, 367.2], [0, 457.3, 248.4], [0, 0, 1.0]])
    u, v = np.meshgrid(np.arange(0, 752, 25.0), np.arange(0, 480, 25.0))
    pts = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2)
    und = seqmod.undistort_points_exactly(pts, K, np.asarray(EUROC_DIST))
    rays = np.concatenate([und[:, 0], np.ones((len(und), 1))], 1)
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, np.asarray(EUROC_DIST))
    assert np.abs(back[:, 0] - pts[:, 0]).max() < 1e-6
