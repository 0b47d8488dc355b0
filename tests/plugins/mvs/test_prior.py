import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.testing import MVSNetSuite, mvs_scores, window_with_sources
from smapkit.core.types import DepthPrior
from smapkit_plugins.mvs.prior import PriorMVS, PriorMVSConfig


class TestPriorMVS(MVSNetSuite):
    """mvs=prior declares ``claims_accuracy = False``: the suite checks that its depth is no worse
    than the interpolation prior it is given, and here that it is that prior exactly."""

    plugin = "prior"

    def test_returns_the_suites_prior_exactly(self, instance):
        pred, prior, _ = mvs_scores(instance, window_with_sources())
        np.testing.assert_array_equal(pred.depth, prior.depth)


def test_prior_passes_through_and_invalid_pixels_become_zero():
    window = window_with_sources(2)
    cam = window.reference.camera
    prior = np.full((cam.height, cam.width), 2.0, np.float32)
    prior[0, 0], prior[0, 1], prior[0, 2], prior[0, 3] = np.nan, np.inf, -1.0, 9.0
    depth = PriorMVS(PriorMVSConfig(max_depth=5.0)).predict(window, DepthPrior(prior)).depth
    assert depth.dtype == np.float32 and depth.shape == prior.shape
    assert (depth[0, :4] == 0).all() and (depth[1:] == 2.0).all()


def test_missing_or_wrong_size_prior_is_one_error():
    window = window_with_sources(2)
    with pytest.raises(SmapkitError, match="without a depth prior"):
        PriorMVS().predict(window, None)
    with pytest.raises(SmapkitError, match="mvs=prior: the prior of keyframe"):
        PriorMVS().predict(window, DepthPrior(np.ones((5, 7), np.float32)))
    with pytest.raises(SmapkitError, match="max_depth"):
        PriorMVS(PriorMVSConfig(max_depth=-1.0))
