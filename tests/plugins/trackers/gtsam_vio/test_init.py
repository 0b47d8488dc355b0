"""The moving start (plugins/trackers/gtsam_vio/init.py): its 1-D scale search and the bundle
adjustment of its structure from motion."""
import numpy as np
import pytest

from smapkit_plugins.trackers.gtsam_vio.frontend import KeyframeTracks
from smapkit_plugins.trackers.gtsam_vio.init import MIN_DEPTH_RATIO, bracketed, bundle_adjust, refine_scale


def _search(error, start, steps=8):
    tried = {s: error(s) for s in start}
    for _ in range(steps):
        s = refine_scale(tried)
        if s is None:
            break
        tried[s] = error(s)
    return min(tried, key=tried.get)


@pytest.mark.parametrize("true_scale", [0.03, 0.37, 1.0, 2.9, 40.0])
def test_the_search_finds_the_minimum_of_an_error_flat_in_scale(true_scale):
    # a window error that grows slowly with the log of the scale error, as a short window's does
    def error(s):
        return 200.0 + 4.0 * np.log(s / true_scale) ** 2

    best = _search(error, [0.7, 1.0, 1.5, 2.0, 3.0], steps=12)
    assert abs(np.log(best / true_scale)) < 0.02


def test_an_end_of_the_tried_range_extends_it_and_a_tried_vertex_stops():
    assert refine_scale({1.0: 5.0, 2.0: 6.0, 4.0: 7.0}) == pytest.approx(0.5)
    assert refine_scale({1.0: 7.0, 2.0: 6.0, 4.0: 5.0}) == pytest.approx(8.0)
    # symmetric parabola around 2: the vertex is the middle point, already tried
    assert refine_scale({1.0: 6.0, 2.0: 5.0, 4.0: 6.0}) is None


def test_a_tolerance_stops_the_search_near_a_tried_scale():
    tried = {1.0: 6.0, 2.0: 5.0, 4.0: 6.05}   # vertex 0.8 % below 2
    s = refine_scale(tried)
    assert s is not None and 1.95 < s < 2.0
    assert refine_scale(tried, tolerance=0.01) is None


def test_a_minimum_is_bracketed_only_between_two_solves_that_did_not_fail():
    assert bracketed({0.7: 401.5, 1.0: 391.1, 1.5: 385.0, 2.0: 391.9, 8.0: 878.6}, 3.0)
    assert not bracketed({0.7: 380.0, 1.0: 391.1, 1.5: 385.0}, 3.0)          # the best is an end
    assert not bracketed({0.7: 430.5, 1.0: 376483.3, 1.5: 581.5}, 3.0)       # a neighbour's solve failed


def _window(points: np.ndarray, centres: np.ndarray, K: np.ndarray):
    """Keyframes (identity rotation, camera centres (M, 3)) seeing ``points`` (N, 3) exactly."""
    kfs, poses = [], []
    for m, c in enumerate(centres):
        pc = points - c
        uv = (K[:2, :2] @ (pc[:, :2] / pc[:, 2:]).T).T + K[:2, 2]
        kfs.append(KeyframeTracks(m, m * 10**8, np.arange(len(points)), uv))
        T = np.eye(4)
        T[:3, 3] = c
        poses.append(T)
    return kfs, np.stack(poses)


def test_bundle_adjustment_drops_a_point_sitting_on_a_camera_and_keeps_the_scene():
    rng = np.random.default_rng(3)
    K = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])
    scene = np.column_stack([rng.uniform(-2, 2, 60), rng.uniform(-1.5, 1.5, 60), rng.uniform(4, 8, 60)])
    centres = np.array([[0.0, 0, 0], [0.1, 0.01, -0.05], [0.2, 0.02, -0.1]])
    # a point on camera 0's ray, 1 % of the scene's depth in front of it: it reprojects exactly
    # in every view (what bundle adjustment leaves after sliding a point near the epipole)
    close = np.array([[0.3, -0.1, 1.0]]) * 0.01 * 6.0
    kfs, poses = _window(np.vstack([scene, close]), centres, K)
    points = {i: X for i, X in enumerate(np.vstack([scene, close]))}
    _, kept, err = bundle_adjust(kfs, poses, points, K, ref=2)
    assert 60 not in kept, "a point closer than MIN_DEPTH_RATIO x the median depth must be dropped"
    assert set(kept) == set(range(60)) and err < 0.1
    assert 0.01 < MIN_DEPTH_RATIO
