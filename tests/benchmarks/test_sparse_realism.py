"""benchmarks/sparse_realism.py: its statistics of sparse depth against ground truth, and its rows."""

import numpy as np
import pytest


def test_point_stats_count_points_and_measure_their_error(load_script):
    sr = load_script("sparse_realism")
    truth = np.full((4, 5), 2.0, np.float32)
    sparse = np.zeros_like(truth)
    sparse[0, :4] = [2.01, 2.02, 1.9, 2.5]          # errors 0.01, 0.02, 0.1, 0.5 m
    sparse[3, 4] = 1.0                               # no ground truth there: counted, not scored
    truth[3, 4] = 0.0
    s = sr.point_stats([(sparse, truth)])
    assert s["views"] == 1 and s["points"] == 5
    assert s["median_error_m"] == pytest.approx(0.06, abs=1e-4)
    assert s["median_rel_error"] == pytest.approx(0.03, abs=1e-4)
    assert s["within_5cm"] == pytest.approx(0.5) and s["over_30cm"] == pytest.approx(0.25)


def test_the_noise_rows_are_the_defaults_and_every_sparse_preset(load_script):
    sr = load_script("sparse_realism")
    rows = sr.noise_rows()
    assert rows["paper noise (defaults)"] == {}
    assert rows["+sparse=vio_like"]["num_points"] == 110      # conf/sparse/vio_like.yaml, read as it is


def test_a_sequence_name_must_be_a_seed_and_a_difficulty(load_script):
    sr = load_script("sparse_realism")
    assert sr.sequence_overrides("2m")[-1] == "dataset.difficulty=medium"
    with pytest.raises(SystemExit, match="1x"):
        sr.sequence_overrides("1x")
