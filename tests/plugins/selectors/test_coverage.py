"""keyframes.skip_covered's test of view coverage, on cameras facing a wall 2 m away."""
from __future__ import annotations

import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import make_pose, so3_exp
from smapkit.core.interfaces import KeyframeMap
from smapkit.core.types import Keyframe, Observations, PinholeCamera
from smapkit_plugins.selectors.coverage import view_coverage
from smapkit_plugins.selectors.penalty import PenaltySelector, PenaltySelectorConfig

CAMERA = PinholeCamera(64, 48, 50.0, 50.0, 31.5, 23.5)
WALL_Z = 2.0


def wall_keyframe(kf_id: int, x: float, z: float = 0.0, observations: int = 30, yaw_deg: float = 0.0) -> Keyframe:
    """A camera at (x, 0, z) looking along +z (turned by ``yaw_deg``) with landmarks on the wall z = 2."""
    pose = make_pose(so3_exp([0.0, np.deg2rad(yaw_deg), 0.0]), [x, 0.0, z])
    rng = np.random.default_rng(kf_id)
    uv = rng.uniform([0, 0], [CAMERA.width, CAMERA.height], size=(observations, 2)).astype(np.float32)
    depth = np.full(observations, WALL_Z - z, np.float32)
    obs = Observations(uv, depth, np.zeros(observations, np.float32), np.arange(observations, dtype=np.int64))
    return Keyframe(kf_id, kf_id, kf_id * 1000, np.zeros((48, 64), np.uint8), CAMERA, pose, obs)


def test_a_view_seen_twice_from_the_same_place_is_covered():
    ref = wall_keyframe(0, 0.0)
    assert view_coverage(ref, [wall_keyframe(1, 0.0), wall_keyframe(2, 0.01)]) == 1.0
    assert view_coverage(ref, [wall_keyframe(1, 0.0)]) == 0.0          # one view is not enough
    assert view_coverage(ref, [wall_keyframe(1, 0.0)], min_views=1) == 1.0


def test_coverage_falls_with_the_overlap():
    ref = wall_keyframe(0, 0.0)
    # the view is 64 / 50 * 2 = 2.56 m wide on the wall: 1.28 m to the side leaves half of it
    half = view_coverage(ref, [wall_keyframe(1, 1.28), wall_keyframe(2, 1.28)])
    assert 0.4 <= half <= 0.6
    assert view_coverage(ref, [wall_keyframe(1, 3.0), wall_keyframe(2, 3.0)]) == 0.0
    assert view_coverage(ref, [wall_keyframe(1, 0.0, yaw_deg=180.0), wall_keyframe(2, 0.0, yaw_deg=180.0)]) == 0.0


def test_a_view_from_much_further_away_does_not_cover():
    ref = wall_keyframe(0, 0.0, z=1.2)            # 0.8 m from the wall; the mapped views are 2 m away
    assert view_coverage(ref, [wall_keyframe(1, 0.0), wall_keyframe(2, 0.0)]) == 0.0
    assert view_coverage(ref, [wall_keyframe(1, 0.0), wall_keyframe(2, 0.0)], max_depth_ratio=3.0) == 1.0


def test_too_few_landmarks_never_count_as_covered():
    ref = wall_keyframe(0, 0.0, observations=5)
    assert view_coverage(ref, [wall_keyframe(1, 0.0), wall_keyframe(2, 0.0)]) == 0.0


def covisible_line(n: int, step: float) -> KeyframeMap:
    kmap = KeyframeMap()
    for i in range(n):
        kmap.add(wall_keyframe(i, step * i))
        for j in range(i):
            kmap.set_covisibility(i, j, 30)
    return kmap


def test_the_selector_skips_covered_references_and_counts_them():
    kmap = covisible_line(12, 0.02)
    plain = PenaltySelector(PenaltySelectorConfig(min_sources=1))
    skipping = PenaltySelector(PenaltySelectorConfig(min_sources=1, skip_covered=0.9))
    plain_windows = [k for k in range(12) if plain.select(kmap, k) is not None]
    kept = [k for k in range(12) if skipping.select(kmap, k) is not None]
    assert plain_windows == list(range(1, 12))
    assert kept == [1, 2]            # after two views 2 cm apart, the next ones add nothing
    assert skipping.stats() == {"windows": 2, "skipped_covered": 9}
    assert plain.stats() == {"windows": 11, "skipped_covered": 0}


def test_a_moving_camera_keeps_getting_depth():
    kmap = covisible_line(12, 0.6)    # each view moves a quarter of its width
    skipping = PenaltySelector(PenaltySelectorConfig(min_sources=1, skip_covered=0.9))
    kept = [k for k in range(12) if skipping.select(kmap, k) is not None]
    assert kept == list(range(1, 12))


@pytest.mark.parametrize("bad", [{"skip_covered": 1.5}, {"skip_covered": -0.1}, {"coverage_window": 0},
                                 {"coverage_min_views": 0}])
def test_bad_coverage_settings_are_refused(bad):
    with pytest.raises(SmapkitError, match="skip_covered"):
        PenaltySelector(PenaltySelectorConfig(**bad))
