"""benchmarks/vio_mapping.py: sequence names, a run's numbers, the row means, and the report."""
from __future__ import annotations

import pytest


def _metrics(ate_m, f, refusion=None, map_scale=None):
    m = {"trajectory": {"ate_rmse_m": ate_m}, "mesh": {"precision": f + 0.05, "recall": f - 0.05, "fscore": f},
         "mapped_keyframes": 30, "timing_ms": {"realtime_factor": 0.6}, "latency": {"p95_s": 2.0}}
    if map_scale:
        m["map_poses"] = {"sim3_scale": map_scale}
    if refusion:
        m["refusion"] = refusion
    return m


def test_a_sequence_name_is_a_seed_and_a_difficulty(load_script):
    vm = load_script("vio_mapping")
    assert vm.sequence_overrides("12m") == ["dataset.scene_seed=12", "dataset.trajectory_seed=12",
                                            "dataset.difficulty=medium"]
    for bad in ("m", "1x", "e1"):
        with pytest.raises(SystemExit, match="a seed and e / m / d"):
            vm.sequence_overrides(bad)


def test_runs_are_scored_and_averaged_per_row(load_script):
    vm = load_script("vio_mapping")
    a = vm.scores(_metrics(0.0212, 0.70, {"keyframes": 30, "moved": 3, "scale_min": 0.98, "scale_max": 1.02}, 0.98))
    b = vm.scores(_metrics(0.0100, 0.80, map_scale=1.01))
    assert a["ate_cm"] == 2.12 and a["depth_scales"] == [0.98, 1.02] and b["depth_scales"] is None
    assert a["map_scale_pct"] == 2.04 and b["map_scale_pct"] == -0.99   # the map 2 % large, 1 % small
    mean = vm.row_means({"1e": a, "2e": b})
    assert mean["fscore"] == pytest.approx(0.75) and mean["ate_cm"] == pytest.approx(1.56)
    assert mean["map_scale_abs_pct"] == pytest.approx(1.515) and mean["latency_p95_s"] == 2.0
    assert "map_scale_abs_pct" not in vm.row_means({"1e": a, "old": vm.scores(_metrics(0.01, 0.8))})
    text = vm.markdown(vm.report_meta(""), {"refuse": {"1e": a, "2e": b}}, "")
    assert "| **refuse** | mean |" in text and "pipeline.refuse_moved=true" in text


def test_every_row_composes_into_the_setting_it_names(load_script):
    from omegaconf import DictConfig, ListConfig, OmegaConf

    from smapkit.mapping.config import compose_config

    vm = load_script("vio_mapping")
    assert vm.ROWS["base"] == []
    for row, overrides in vm.ROWS.items():
        cfg = compose_config(overrides)
        assert OmegaConf.get_type(cfg.tracker).__name__ == "GtsamVioConfig", row   # the shipped tracker in every row
        for item in overrides:
            key, value = item.lstrip("+").split("=")
            node = OmegaConf.select(cfg, key)
            if isinstance(node, ListConfig):   # a list reads back element by element
                assert OmegaConf.to_container(node) == OmegaConf.from_dotlist([f"v={value}"]).v, (row, item)
            elif not isinstance(node, DictConfig):   # a stage-group choice composes; a setting reads back
                assert str(node).lower() == value.lower(), (row, item)
