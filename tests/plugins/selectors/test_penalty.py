"""keyframes=penalty on hand-made keyframe maps: a line of cameras 5 cm apart."""
from __future__ import annotations

import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import make_pose, so3_exp
from smapkit.core.interfaces import KeyframeMap
from smapkit.core.types import Keyframe, Observations, PinholeCamera
from smapkit_plugins.selectors.penalty import SPEC, PenaltySelector, PenaltySelectorConfig, penalty

CAMERA = PinholeCamera(64, 48, 50.0, 50.0, 31.5, 23.5)


def keyframe(kf_id: int, world_T_cam: np.ndarray) -> Keyframe:
    return Keyframe(kf_id, kf_id, kf_id * 1000, np.zeros((48, 64), np.uint8), CAMERA, world_T_cam,
                    Observations.empty())


def line_map(n: int = 21, step: float = 0.05, weight: int = 100) -> KeyframeMap:
    """Keyframes 0..n-1 at x = step * id, all covisible with the last one with ``weight``.

    The last one sits 1 um further, so that no distance falls exactly on p_th = 0.20.
    """
    kmap = KeyframeMap()
    for i in range(n):
        kmap.add(keyframe(i, make_pose(np.eye(3), [step * i + (1e-6 if i == n - 1 else 0.0), 0.0, 0.0])))
    for i in range(n - 1):
        kmap.set_covisibility(n - 1, i, weight)
    return kmap


def sources(window) -> list[int]:
    return [s.keyframe_id for s in window.sources]


def test_spec_and_defaults():
    assert SPEC.name == "penalty" and SPEC.target is PenaltySelector
    cfg = PenaltySelectorConfig()
    assert (cfg.num_sources, cfg.p_th, cfg.t_th, cfg.candidate_pool, cfg.fallback) == (7, 0.20, 0.25, 30, "last")


def test_penalty_values():
    assert penalty(make_pose(np.eye(3), [0.25, 0, 0])) == pytest.approx(0.0)
    assert penalty(make_pose(np.eye(3), [0.20, 0, 0])) == pytest.approx(5 * 0.05**2)  # alpha 5 below t_th
    assert penalty(make_pose(np.eye(3), [0.30, 0, 0])) == pytest.approx(0.05**2)  # alpha 1 above
    theta = np.deg2rad(20.0)
    rotated = make_pose(so3_exp([0, theta, 0]), [0, 0.25, 0])
    assert penalty(rotated) == pytest.approx(4 / 3 * (1 - np.cos(theta)))  # 2/3 tr(I - R)


def test_baselines_near_t_th_are_preferred():
    kmap = line_map()
    window = PenaltySelector().select(kmap, 20)
    assert window.reference.keyframe_id == 20
    # distances to x = 1.0: kf 15 is 0.25 m away; kf 17-19 are closer than p_th = 0.20
    assert sources(window) == [15, 14, 13, 16, 12, 11, 10]


def test_weak_covisibility_is_penalised_and_very_weak_is_dropped():
    kmap = line_map()
    kmap.set_covisibility(20, 14, 35)  # in (100/3, 100/2.5): +2.0
    kmap.set_covisibility(20, 13, 30)  # <= 100/3: not a candidate
    kmap.set_covisibility(20, 9, 0)    # not covisible
    selector = PenaltySelector()
    assert sources(selector.select(kmap, 20)) == [15, 16, 12, 11, 10, 8, 7]
    scored = dict((k, p) for p, k in selector.scored_candidates(kmap, 20))
    assert 13 not in scored and 9 not in scored and scored[14] == pytest.approx(2.0 + 0.05**2)


def test_rotation_counts_in_the_penalty():
    kmap = KeyframeMap()
    kmap.add(keyframe(0, make_pose(so3_exp([0, np.deg2rad(30), 0]), [0.25, 0, 0])))
    kmap.add(keyframe(1, make_pose(np.eye(3), [0.35, 0, 0])))
    kmap.add(keyframe(2, make_pose(np.eye(3), [0.0, 0, 0])))
    kmap.set_covisibility(2, 0, 50)
    kmap.set_covisibility(2, 1, 50)
    window = PenaltySelector(PenaltySelectorConfig(num_sources=2)).select(kmap, 2)
    assert sources(window) == [1, 0]


def test_fallbacks_when_too_few_candidates():
    kmap = line_map()
    last = PenaltySelector(PenaltySelectorConfig(candidate_pool=3))  # kf 17-19: all too close
    assert sources(last.select(kmap, 20)) == [19, 18, 17, 16, 15, 14, 13]
    fill = PenaltySelector(PenaltySelectorConfig(candidate_pool=6, fallback="fill"))  # 14-16 qualify
    assert sources(fill.select(kmap, 20)) == [15, 14, 16, 19, 18, 17, 13]
    wait = PenaltySelector(PenaltySelectorConfig(candidate_pool=6, fallback="none"))
    assert wait.select(kmap, 20) is None


def test_waits_until_enough_keyframes():
    kmap = line_map(n=2)
    assert PenaltySelector().select(kmap, 1) is None  # one earlier keyframe < min_sources = 2
    kmap = line_map(n=3)
    assert sources(PenaltySelector().select(kmap, 2)) == [1, 0]
    assert PenaltySelector(PenaltySelectorConfig(min_sources=3)).select(kmap, 2) is None


def test_only_keyframes_before_the_reference_are_used():
    kmap = line_map()
    kmap.add(keyframe(21, make_pose(np.eye(3), [1.25, 0, 0])))  # 0.25 m from kf 20, but newer
    kmap.set_covisibility(20, 21, 100)
    assert 21 not in sources(PenaltySelector().select(kmap, 20))


def test_bad_config_and_unknown_reference():
    with pytest.raises(SmapkitError, match="fallback"):
        PenaltySelector(PenaltySelectorConfig(fallback="nearest"))
    with pytest.raises(SmapkitError, match="min_sources"):
        PenaltySelector(PenaltySelectorConfig(min_sources=9))
    with pytest.raises(SmapkitError, match="not in the map"):
        PenaltySelector().select(line_map(n=3), 7)
