"""benchmarks/knobs.py: every row's overrides compose, on the runs' base (ground-truth poses),
into the config they name (no runs here), and the check's source cap reaches the refining sweep."""
from __future__ import annotations



def test_every_row_composes_into_the_setting_it_names(load_script):
    from omegaconf import DictConfig, OmegaConf

    from smapkit.mapping.config import compose_config

    knobs = load_script("knobs")
    assert "tracker=groundtruth" in knobs.BASE   # the rows were measured with ground-truth poses
    for row, overrides in knobs.ROWS.items():
        cfg = compose_config([*knobs.BASE, *overrides])
        for item in overrides:
            key, value = item.split("=")
            node = OmegaConf.select(cfg, key)
            if isinstance(node, DictConfig):   # a stage-group choice: that plugin's settings
                alone = OmegaConf.select(compose_config([*knobs.BASE, item]), key)
                default = OmegaConf.select(compose_config(knobs.BASE), key)
                assert set(node) == set(alone) != set(default), (row, item)
            else:
                assert str(node).lower() == value.lower(), (row, item)


def test_the_check_uses_at_most_its_own_source_cap():
    from smapkit_plugins.mvs.planesweep import PlaneSweepConfig
    from smapkit_plugins.networks.plugins import refining_sweep

    assert refining_sweep(PlaneSweepConfig(max_sources=4), 256, 192, 7, "cpu").config.max_sources == 4
    assert refining_sweep(PlaneSweepConfig(max_sources=7), 256, 192, 5, "cpu").config.max_sources == 5
