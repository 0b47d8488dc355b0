"""Depth maps: the units check and resampling into the colour camera."""
from pathlib import Path

import numpy as np
import pytest

from smapkit.datasets.depth import DepthToColour, check_depth_units
from smapkit.core.errors import DataError


def test_depth_units_check():
    depth = np.full((20, 20), 2.0, np.float32)
    check_depth_units(depth, Path("d.png"), "millimetres")
    with pytest.raises(DataError, match="implausible"):
        check_depth_units(depth * 10, Path("d.png"), "millimetres")          # 20 m median
    with pytest.raises(DataError, match="implausible"):
        check_depth_units(depth / 40, Path("d.png"), "1/5000 m")             # 5 cm median
    check_depth_units(np.zeros((20, 20), np.float32), Path("d.png"), "mm")   # nothing valid: no verdict


def test_depth_to_colour_is_an_intrinsics_remap():
    from smapkit.core.types import PinholeCamera

    colour = PinholeCamera(64, 48, 50.0, 50.0, 31.5, 23.5)
    same = DepthToColour(colour, colour)
    depth = np.random.default_rng(0).random((48, 64)).astype(np.float32)
    np.testing.assert_array_equal(same(depth), depth)               # identical cameras: unchanged
    half = PinholeCamera(32, 24, 25.0, 25.0, 15.5, 11.5)            # the same view at half the size
    up = DepthToColour(half, colour)(depth[::2, ::2].copy())
    assert up.shape == (48, 64) and (up > 0).all()
    narrow = PinholeCamera(64, 48, 60.0, 60.0, 31.5, 23.5)          # narrower view: colour border empty
    out = DepthToColour(narrow, colour)(np.ones((48, 64), np.float32))
    assert (out[:, 0] == 0).all() and (out[24, 10:54] == 1).all()
