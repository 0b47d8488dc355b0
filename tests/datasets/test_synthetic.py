"""The synthetic dataset: a tiny cached sequence read through the EuRoC loader."""
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset, sequence_config


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    config = SyntheticConfig(duration_s=1.0, width=128, height=96, imu_noise=False,
                             distortion="-0.2 0.04 0 0", cache_dir=str(cache))
    return config, SyntheticDataset(config)


def test_sequence_config_mirrors_the_fields():
    from smapkit.world.sequence import SequenceConfig

    seq = sequence_config(SyntheticConfig(scene_seed=3, difficulty="medium", gray=True, distortion="0.1,0,0,0"))
    assert isinstance(seq, SequenceConfig)
    assert (seq.scene_seed, seq.difficulty, seq.gray, tuple(seq.distortion)) == (3, "medium", True, (0.1, 0, 0, 0))
    default = sequence_config(SyntheticConfig())
    assert (default.width, default.height, default.duration_s, default.gray) == (512, 384, 15.0, False)


def test_frames_imu_and_groundtruth(tiny):
    config, ds = tiny
    assert len(ds) == 20 and ds.skipped == {}
    cam = ds.rig.camera
    assert (cam.width, cam.height) == (128, 96) and cam.distortion == ()
    assert ds.imu.rate_hz == pytest.approx(200.0)
    frames = list(ds)
    assert frames[0].image.shape == (96, 128, 3)
    assert [len(f.imu) for f in frames] == [0] + [10] * 19
    assert all(f.gt_world_T_cam is not None and f.gt_depth is not None for f in frames)
    assert not np.allclose(ds.rig.imu_T_cam, np.eye(4))


def test_depth_lands_on_the_groundtruth_surface(tiny):
    _, ds = tiny
    points = ds.groundtruth_points()
    assert points is not None and points.shape[1] == 3 and len(points) > 1000
    tree = cKDTree(points)
    for frame in list(ds)[::9]:
        v, u = np.nonzero(frame.gt_depth > 0)
        z = frame.gt_depth[v, u].astype(np.float64)
        cam = frame.camera
        pts = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], 1)[::5]
        world = pts @ frame.gt_world_T_cam[:3, :3].T + frame.gt_world_T_cam[:3, 3]
        dist, _ = tree.query(world)
        assert np.median(dist) < 0.03                           # surface samples ~1 cm apart


def test_gyro_integrates_to_the_groundtruth_rotation(tiny):
    _, ds = tiny
    frames = list(ds)
    R_ic = ds.rig.imu_T_cam[:3, :3]
    R_imu = np.eye(3)
    prev = frames[0].timestamp_ns
    for f in frames[1:]:
        for s in f.imu:                                         # sample at t covers (t - dt, t]
            R_imu = R_imu @ Rotation.from_rotvec(s.gyro * (s.timestamp_ns - prev) * 1e-9).as_matrix()
            prev = s.timestamp_ns
    R_gt = frames[0].gt_world_T_cam[:3, :3].T @ frames[-1].gt_world_T_cam[:3, :3]   # cam0 -> camN
    R_pred = R_ic.T @ R_imu @ R_ic
    err = Rotation.from_matrix(R_gt.T @ R_pred).magnitude()
    assert np.degrees(Rotation.from_matrix(R_gt).magnitude()) > 1.0   # the camera did rotate
    assert np.degrees(err) < 0.5


def test_second_build_reuses_the_cache(tiny, monkeypatch):
    from smapkit.world import sequence as seqmod

    def boom(*a, **k):
        raise AssertionError("rendered the cached sequence again")
    monkeypatch.setattr(seqmod, "write_sequence", boom)   # a second render is impossible
    monkeypatch.setattr(seqmod, "Renderer", boom)
    config, ds = tiny
    again = SyntheticDataset(config)
    assert again.sequence_path == ds.sequence_path
    assert again.records[5].timestamp_ns == ds.records[5].timestamp_ns


def test_depth_maps_read_on_demand_match_the_stream():
    from smapkit.testing import check_depth_on_demand, small_sequence

    check_depth_on_demand(small_sequence()[1])
