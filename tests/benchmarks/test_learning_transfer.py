"""benchmarks/learning_transfer.py: the held-out level a target needs, read off the lineage's line."""

import pytest


def test_the_needed_held_out_level_is_where_the_line_meets_the_target(load_script):
    lt = load_script("learning_transfer")
    held = [0.13, 0.11, 0.10]
    scored = [2.0 * h - 0.1 for h in held]                  # an exact line: scored = 2 held - 0.1
    fit = lt.fit_target(held, scored, target=0.08, better="lower")
    assert fit["slope"] == pytest.approx(2.0) and fit["r"] == pytest.approx(1.0)
    assert fit["needed_abs_diff"] == pytest.approx(0.09)    # 2 * 0.09 - 0.1 = 0.08


def test_a_target_the_line_never_reaches_has_no_level(load_script):
    lt = load_script("learning_transfer")
    held = [0.13, 0.11, 0.10]
    # mesh F that falls as held-out AbsDiff falls: training does not move it towards plane sweep's
    assert lt.fit_target(held, [0.70, 0.66, 0.64], target=0.80, better="higher")["needed_abs_diff"] is None
    # AbsDiff that would meet the target only below zero held-out error
    assert lt.fit_target(held, [0.39, 0.37, 0.36], target=0.196, better="lower")["needed_abs_diff"] is None


def test_cpu_hours_double_per_gain_of_held_out_error(load_script):
    lt = load_script("learning_transfer")
    assert lt.cpu_hours_for(0.07, now_abs_diff=0.09, now_cpu_hours=20.0, gain=0.01) == pytest.approx(80.0)
    assert lt.cpu_hours_for(0.10, now_abs_diff=0.09, now_cpu_hours=20.0, gain=0.01) == pytest.approx(20.0)
    assert lt.cpu_hours_for(None, now_abs_diff=0.09, now_cpu_hours=20.0, gain=0.01) is None
