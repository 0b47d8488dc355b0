"""benchmarks/ablation_weights.py: the command each preset trains with, and the files it ships."""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]


def _args(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"train": "/data/ablation", "steps": 100, "lr": 1e-4, "threads": 1, **kw})


def test_every_preset_trains_from_the_same_file_with_the_same_budget(load_script):
    mod = load_script("ablation_weights")
    commands = {p: mod.train_command(p, _args(), Path("/runs") / p) for p in mod.PRESETS}
    assert {"simplerecon", "spa"} <= set(commands) and len(commands) == 13
    shared = [a for a in commands["spa"] if not a.startswith(("+model=", "model.", "train.out_dir=", "hydra.run.dir="))]
    for preset, cmd in commands.items():
        assert f"+model={preset}" in cmd and "train.init_partial=true" in cmd
        assert [a for a in cmd if not a.startswith(("+model=", "model.", "train.out_dir=", "hydra.run.dir="))] == shared
        assert any(a.startswith("model.completion_weights=") for a in cmd) == (preset != "simplerecon")
    assert f"train.init={ROOT / 'weights' / 'simplerecon.pt'}" in shared and "data.val=" in shared


def test_a_shipped_file_is_the_mvs_module_in_half_precision_and_loads_as_float32(load_script, tmp_path):
    from smapkit_plugins.networks.checkpoint import build_module
    from smapkit_plugins.networks.mvs import MVSNet, MVSNetConfig

    mod = load_script("ablation_weights")
    src = ROOT / "weights" / "simplerecon.pt"
    dst = tmp_path / "ablations" / "simplerecon.pt"
    budget = mod.budget(_args())
    mod.half_precision_mvs(src, dst, budget)
    assert dst.stat().st_size < 0.6 * src.stat().st_size
    assert mod.has_budget(dst, budget) and not mod.has_budget(dst, mod.budget(_args(steps=200)))
    full = build_module(src, "mvs", MVSNet, MVSNetConfig, "test")
    half = build_module(dst, "mvs", MVSNet, MVSNetConfig, "test")
    for (name, a), b in zip(full.state_dict().items(), half.state_dict().values()):
        assert b.dtype == a.dtype, name
        if a.is_floating_point():
            torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-4)
