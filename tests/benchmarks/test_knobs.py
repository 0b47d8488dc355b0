"""benchmarks/knobs.py: every row's overrides compose into the config they name (no runs here),
and the check's source cap reaches the refining sweep."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    """The script as a module; benchmarks/ is on sys.path only while it loads (its modules
    must not shadow others for the rest of the session)."""
    spec = importlib.util.spec_from_file_location("knobs_bench", ROOT / "benchmarks" / "knobs.py")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return module


@pytest.mark.parametrize("row", list(_bench().ROWS))
def test_every_row_composes_into_the_setting_it_names(row):
    from omegaconf import OmegaConf

    from smapkit.mapping.config import compose_config

    overrides = _bench().ROWS[row]
    cfg = compose_config(overrides)
    for item in overrides:
        key, value = item.split("=")
        assert str(OmegaConf.select(cfg, key)) == value


def test_the_check_uses_at_most_its_own_source_cap():
    from smapkit_plugins.mvs.planesweep import PlaneSweepConfig
    from smapkit_plugins.networks.plugins import refining_sweep

    assert refining_sweep(PlaneSweepConfig(max_sources=4), 256, 192, 7, "cpu").config.max_sources == 4
    assert refining_sweep(PlaneSweepConfig(max_sources=7), 256, 192, 5, "cpu").config.max_sources == 5
