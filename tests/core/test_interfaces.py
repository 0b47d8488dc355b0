"""Every installed plugin of a stage runs that stage's shared suite (smapkit.testing)."""
from smapkit.core.registry import default_registry
from smapkit.testing import SUITES

#: plugins whose own test module runs the suite with a documented setting instead of the
#: default config: gtsam_vio initialises after the suite's 40 frames with its default
#: parallax (tests/plugins/trackers/gtsam_vio/test_tracker.py::TestGtsamVio, with its known shortfall);
#: gtsam_vo runs it there too (TestGtsamVo), once
OWN_SUITE = {("tracker", "gtsam_vio"), ("tracker", "gtsam_vo")}

for _group, _suite in SUITES.items():
    for _name in sorted(default_registry().specs(_group)):
        if (_group, _name) in OWN_SUITE:
            continue
        _cls = type(f"Test{_suite.__name__}_{_name}", (_suite,), {"plugin": _name})
        globals()[_cls.__name__] = _cls


def test_keyframe_map_covisibility_counts_shared_landmarks():
    """The indexed covisibility equals counting shared landmarks pair by pair, in order."""
    import numpy as np

    from smapkit.core.interfaces import KeyframeMap
    from smapkit.core.types import Keyframe, Observations

    rng = np.random.default_rng(0)
    kmap, stored = KeyframeMap(), []
    for i in range(120):
        ids = np.unique(rng.integers(max(0, 20 * i - 300), 20 * i + 200, 150)).astype(np.int64)
        n = len(ids)
        kf = Keyframe(i, i, i, None, None, np.eye(4), Observations(np.zeros((n, 2), np.float32),
                      np.ones(n, np.float32), np.zeros(n, np.float32), ids))
        expected = {}
        for other in stored:
            shared = len(set(ids.tolist()) & set(other.observations.landmark_ids.tolist()))
            if shared:
                expected[other.keyframe_id] = shared
        kmap.add(kf)
        stored.append(kf)
        assert list(kmap.covisibility(i).items()) == list(expected.items())
        for other, shared in expected.items():
            assert kmap.covisibility(other)[i] == shared


def test_keyframe_map_releases_images_older_than_the_history():
    import numpy as np

    from smapkit.core.interfaces import KeyframeMap
    from smapkit.core.types import Keyframe, Observations

    kmap = KeyframeMap()
    for i in range(10):
        kmap.add(Keyframe(i, i, i, np.zeros((4, 4, 3), np.uint8), None, np.eye(4), Observations.empty(),
                          gt_depth=np.ones((4, 4), np.float32)))
    assert kmap.images_held() == 10
    assert kmap.release_before(6, history=2) == 4          # 0..3 released, 4 and 5 still sources
    assert [kmap.get(i).image is None for i in range(10)] == [True] * 4 + [False] * 6
    assert kmap.get(0).gt_depth is None and kmap.get(4).gt_depth is not None
    assert kmap.release_before(5, history=2) == 0 and kmap.images_held() == 6   # never re-counted
    kmap.update_pose(0, np.diag([1.0, 1.0, 1.0, 1.0]))      # a refined pose keeps the release
    assert kmap.get(0).image is None and kmap.ids() == list(range(10))
    assert kmap.release_before(9, history=0) == 5 and kmap.images_held() == 1


def test_keyframe_windows_are_the_selectors_windows_of_each_new_keyframe():
    from smapkit.core.interfaces import keyframe_windows
    from smapkit.testing import build, small_sequence

    _, ds = small_sequence()
    windows = list(keyframe_windows(ds, build("tracker", "groundtruth"), build("keyframes", "penalty")))
    refs = [w.reference.keyframe_id for w in windows]
    assert len(refs) >= 3 and refs == sorted(set(refs))
    assert all(s.keyframe_id < w.reference.keyframe_id for w in windows for s in w.sources)
    short = list(keyframe_windows(ds, build("tracker", "groundtruth"), build("keyframes", "penalty"), max_frames=20))
    assert 0 < len(short) < len(windows)
    assert max(w.reference.frame_index for w in short) < 20
