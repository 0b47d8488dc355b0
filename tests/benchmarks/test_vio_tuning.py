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
