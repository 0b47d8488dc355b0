"""What the tracker does with landmarks (plugins/trackers/gtsam_vio/landmarks.py), on the suite's short
rendered sequence: the keyframes it hands to the map and the landmark depths they carry."""
import numpy as np
import pytest

from smapkit.core.geometry import pose_distance
from smapkit.core.interfaces import KeyframeMap
from smapkit.testing import small_sequence
from smapkit_plugins.trackers.gtsam_vio.config import GtsamVoConfig
from smapkit_plugins.trackers.gtsam_vio.tracker import GtsamVioConfig, GtsamVioTracker

SHORT_INIT = GtsamVioConfig(init_kf_parallax_deg=1.0, init_min_span_s=1.0, init_keyframes=10, refine_after_s=[])


@pytest.fixture(scope="module", params=["gtsam_vio", "gtsam_vo"])
def mapped(request):
    frames, ds = small_sequence()
    config = SHORT_INIT if request.param == "gtsam_vio" else GtsamVoConfig()
    tracker = GtsamVioTracker(config)
    kmap = KeyframeMap()
    tracker.start(ds.rig, kmap)
    results = [tracker.track(f) for f in frames]
    tracker.finish()
    return request.param, tracker, kmap, results


def test_map_keyframes_are_spaced_by_the_map_distance(mapped):
    _, tracker, kmap, results = mapped
    made = [r.keyframe for r in results if r.keyframe is not None]
    assert len(made) >= 3 and [k.keyframe_id for k in made] == kmap.ids()
    d = tracker.config.map_keyframe_distance
    for a, b in zip(made, made[1:]):
        assert pose_distance(np.linalg.inv(a.world_T_cam) @ b.world_T_cam)[0] >= d - 1e-9


def test_landmark_depths_in_map_keyframes_match_the_rendered_scene(mapped):
    name, tracker, kmap, _ = mapped
    frames, _ = small_sequence()
    rel, reproj = [], []
    for kid in kmap.ids():
        kf = kmap.get(kid)
        obs = kf.observations
        assert len(obs.uv) == len(obs.depth) == len(obs.landmark_ids) > 10
        assert (obs.depth > 0).all() and len(np.unique(obs.landmark_ids)) == len(obs.landmark_ids)
        u = np.clip(np.round(obs.uv[:, 0]).astype(int), 0, kf.camera.width - 1)
        v = np.clip(np.round(obs.uv[:, 1]).astype(int), 0, kf.camera.height - 1)
        gt = frames[kf.frame_index].gt_depth[v, u]       # the test's own ground truth
        has = gt > 0
        rel.append(obs.depth[has] / gt[has])
        reproj.append(obs.reproj_error)
    # one scale factor for the whole map: gtsam_vo has none, and gtsam_vio's 1 s start on this
    # 3 s sequence leaves it ~20 % off (its metric scale is measured in benchmarks/vio.py);
    # what is checked is that the depths agree with the scene up to that one factor
    ratio = np.concatenate(rel)
    ratio = ratio / np.median(ratio)
    spread = float(np.median(np.abs(ratio - 1.0)))
    assert spread < 0.15, f"{name}: median relative depth error {spread:.3f} after one scale factor"
    assert np.concatenate(reproj).max() <= tracker.config.backend.outlier_px + 1e-6
