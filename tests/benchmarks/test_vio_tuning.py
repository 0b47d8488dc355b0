"""benchmarks/vio_tuning.py: its rows are real tracker settings, its sequences never the held-out ones."""

import pytest


def test_every_row_sets_what_it_names(load_script):
    tuning = load_script("vio_tuning")
    default = tuning.tracker_config([])
    for name, overrides in tuning.ROWS.items():
        cfg = tuning.tracker_config(overrides)
        for item in overrides:
            key, value = item.split("=", 1)
            obj = cfg
            for part in key.split(".")[:-1]:
                obj = getattr(obj, part)
            assert str(getattr(obj, key.split(".")[-1])).replace(" ", "") == value, (name, item)
        assert (cfg != default) == bool(overrides), name


def test_a_typo_in_a_row_is_an_error(load_script):
    tuning = load_script("vio_tuning")
    with pytest.raises(Exception, match="refine_aftr_s"):
        tuning.tracker_config(["refine_aftr_s=[3.0]"])


def test_sequences_are_tuning_seeds_only(load_script):
    tuning = load_script("vio_tuning")
    assert tuning.parse_sequence("3m") == (3, "medium")
    for bad in ("101e", "3x", "e"):
        with pytest.raises(ValueError):
            tuning.parse_sequence(bad)


def test_the_means_skip_a_run_without_an_ate_and_say_how_many_remain(load_script):
    tuning = load_script("vio_tuning")
    runs = [{"sequence": s, "variant": "plain", "row": "default", "ate_rmse_m": ate, "scale_error": 0.01,
             "initialised_at_frame": 80, "frontend_ms": 8.0, "backend_ms_per_kf": 50.0, "cpu_s": 40.0}
            for s, ate in (("1e", 0.02), ("2e", 0.04), ("3e", None))]
    result = tuning.report_meta("") | {"duration_s": 60.0, "rows": ["default"], "variants": ["plain"],
                                       "overrides": {"default": []}, "note": "", "runs": runs}
    text = tuning.render(result)
    assert "| default | plain | 2 | 0.03 | 0.01 | 40 |" in text
