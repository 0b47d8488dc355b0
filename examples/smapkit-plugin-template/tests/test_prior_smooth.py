"""The template plugin passes smapkit's shared MVS suite, plus a test of its own."""
import numpy as np

from smapkit.testing import MVSNetSuite, build, window_with_sources
from smapkit.core.types import DepthPrior


class TestPriorSmooth(MVSNetSuite):
    plugin = "prior_smooth"  # the entry-point name of pyproject.toml


def test_depth_edges_survive_the_smoothing():
    window = window_with_sources()
    h, w = window.reference.camera.height, window.reference.camera.width
    step = np.ones((h, w), np.float32)
    step[:, w // 2:] = 3.0                      # a 2 m depth edge
    pred = build("mvs", "prior_smooth").predict(window, DepthPrior(step))
    assert np.allclose(pred.depth[:, : w // 2 - 2], 1.0, atol=1e-3)
    assert np.allclose(pred.depth[:, w // 2 + 2:], 3.0, atol=1e-3)
    assert pred.confidence.shape == (h, w) and 0 <= pred.confidence.min() <= pred.confidence.max() <= 1
