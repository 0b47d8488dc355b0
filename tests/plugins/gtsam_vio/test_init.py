"""The moving start's 1-D scale search (plugins/gtsam_vio/init.py)."""
import numpy as np
import pytest

from smapkit_plugins.gtsam_vio.init import refine_scale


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
