import math

import numpy as np
import pytest

from smapkit.evaluation.depth import METRIC_KEYS, DepthAccumulator, depth_metrics, resize_nearest

GT = np.array([[1.0, 2.0], [4.0, 0.0]], np.float32)
PRED = np.array([[1.08, 1.7], [0.0, 3.0]], np.float32)


def expected_two_pixels():
    """Hand-computed on the pixels (1.08 vs 1) and (1.7 vs 2)."""
    p = np.array([1.08, 1.7], np.float32).astype(np.float64)
    g = np.array([1.0, 2.0])
    return {
        "abs_diff": (abs(p[0] - 1) + abs(p[1] - 2)) / 2,          # ~ (0.08 + 0.3) / 2
        "abs_rel": (abs(p[0] - 1) / 1 + abs(p[1] - 2) / 2) / 2,   # ~ (0.08 + 0.15) / 2
        "sq_rel": ((p[0] - 1) ** 2 / 1 + (p[1] - 2) ** 2 / 2) / 2,
        "rmse": math.sqrt(((p[0] - 1) ** 2 + (p[1] - 2) ** 2) / 2),
        "rmse_log": math.sqrt(((math.log(p[0])) ** 2 + (math.log(p[1] / 2)) ** 2) / 2),
        "delta_1.05": 0.0,   # ratios 1.08 and 1.176
        "delta_1.10": 0.5,
        "delta_1.25": 1.0,
    }, g


def test_hand_computed_metrics():
    m = depth_metrics(PRED, GT)
    exp, _ = expected_two_pixels()
    assert m["abs_diff"] == pytest.approx(0.19, abs=1e-6)
    assert m["abs_rel"] == pytest.approx(0.115, abs=1e-6)
    for k in METRIC_KEYS:
        assert m[k] == pytest.approx(exp[k], rel=1e-9, abs=1e-12), k
    # the GT pixel 4.0 has prediction 0: left out of the errors, counted as missing
    assert m["valid_pred_fraction"] == pytest.approx(2 / 3)
    assert m["valid_pixels"] == 2


def test_max_depth_cap_and_min_depth():
    m = depth_metrics(PRED, GT, max_depth=3.0)
    assert m["valid_pred_fraction"] == 1.0 and m["valid_pixels"] == 2
    # min_depth above 1 m drops the first pixel
    m = depth_metrics(PRED, GT, min_depth=1.5)
    assert m["valid_pixels"] == 1
    assert m["abs_diff"] == pytest.approx(0.3, abs=1e-6)


def test_invalid_values_in_gt_and_pred_are_ignored():
    gt = GT.copy()
    gt[0, 1] = np.nan
    pred = PRED.copy()
    pred[0, 0] = np.inf
    m = depth_metrics(pred, gt)
    assert m["valid_pixels"] == 0 and math.isnan(m["abs_rel"])
    assert m["valid_pred_fraction"] == 0.0


def test_prediction_resized_with_nearest():
    big = np.kron(PRED, np.ones((3, 3), np.float32))  # 6x6 blocks
    assert np.array_equal(resize_nearest(big, 2, 2), PRED)
    assert depth_metrics(big, GT) == depth_metrics(PRED, GT)
    up = resize_nearest(np.array([[1.0, 2.0]]), 2, 4)
    assert np.array_equal(up, [[1, 1, 2, 2], [1, 1, 2, 2]])


def test_accumulator_averages_per_frame():
    acc = DepthAccumulator()
    gt = np.ones((2, 2), np.float32)
    acc.add(np.array([[2.0, 0], [0, 0]], np.float32), gt)   # 1 pixel, error 1, fraction 1/4
    acc.add(np.ones((2, 2), np.float32), gt)                # 4 pixels, error 0
    acc.add(np.ones((2, 2), np.float32), np.zeros((2, 2), np.float32))  # no GT: skipped
    r = acc.result()
    assert r["abs_diff"] == pytest.approx(0.5)  # per-frame mean (pixel mean would be 0.2)
    assert r["delta_1.25"] == pytest.approx(0.5)
    assert r["valid_pred_fraction"] == pytest.approx((0.25 + 1.0) / 2)
    assert r["frames"] == 2 and r["frames_skipped"] == 1
    assert set(METRIC_KEYS) <= set(r)
    for k in ("delta_1.05", "delta_1.10", "delta_1.25", "valid_pred_fraction"):
        assert 0.0 <= r[k] <= 1.0


def test_accumulator_empty_prediction_counts_in_fraction_only():
    acc = DepthAccumulator()
    gt = np.ones((2, 2), np.float32)
    acc.add(np.zeros((2, 2), np.float32), gt)
    with pytest.raises(ValueError):
        acc.result()
    acc.add(np.ones((2, 2), np.float32), gt)
    r = acc.result()
    assert r["abs_diff"] == 0.0 and r["valid_pred_fraction"] == 0.5 and r["frames"] == 1
