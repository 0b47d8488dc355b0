"""`python -m smapkit.adapt` (smapkit/adapt.py) with mvs=spa: collect blind windows, adapt, map with the adapted weights."""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from smapkit import adapt
from smapkit.mapping.config import compose_config
from smapkit.core.errors import SmapkitError
from smapkit.core.geometry import sparse_depth_map
from smapkit.mapping.runner import run
from smapkit_plugins.networks.checkpoint import read_weights, save_weights
from smapkit_plugins.networks.completion import CompletionNet
from smapkit_plugins.networks.mvs import MVSNet

from .conftest import SMALL_COMPLETION, small_mvs

TINY = ["tracker=groundtruth", "dataset.width=128", "dataset.height=96", "dataset.duration_s=3", "evaluation.mesh_samples=20000",
        "pipeline.parallel=false", "progress.enabled=false"]


@pytest.fixture(scope="module")
def small_weights(tmp_path_factory):
    torch.manual_seed(0)
    completion = CompletionNet(SMALL_COMPLETION)
    mvs = MVSNet(small_mvs(volume="prior", fuse="decoder", prior_residual=True,
                           prior_feature_channels=completion.feature_channels))
    path = tmp_path_factory.mktemp("weights") / "small.pt"
    save_weights(path, {"completion": completion, "mvs": mvs})
    return path


def _run_args(weights):
    return [*TINY, "completer=spa", f"completer.weights={weights}", "completer.height=64",
            "mvs=spa", f"mvs.weights={weights}", "mvs.height=64"]


def test_split_arguments_separates_adaptation_options():
    run, options, app = adapt.split_arguments(["mvs=spa", "adapt.steps=5", "adapt.out=/tmp/x", "seed=3"])
    assert run == ["mvs=spa", "seed=3"] and options == {"steps": "5"} and app == {"out": "/tmp/x"}
    with pytest.raises(SmapkitError, match="adapt.KEY=VALUE"):
        adapt.split_arguments(["adapt.steps"])


def test_windows_carry_no_ground_truth():
    windows = adapt.collect_windows(compose_config(TINY))
    assert windows
    for w in windows:
        for kf in (w.reference, *w.sources):
            assert kf.gt_depth is None and kf.gt_world_T_cam is None


def test_adapt_writes_weights_report_and_a_mapping_run(small_weights, tmp_path):
    """Adapted on the first 30 frames (1.5 s) of the 3 s sequence and mapped there; then the
    last 30 frames, which adaptation never saw, are mapped with the weights before and after."""
    out = tmp_path / "run"
    rc = adapt.main([*_run_args(small_weights), "dataset.max_frames=30", "adapt.steps=12", "adapt.lr=1e-3",
                     "adapt.log_every=4", f"adapt.out={out}"])
    assert rc == 0
    report = json.loads((out / "adapt.json").read_text())
    assert report["windows"] > 0 and [h["step"] for h in report["history"]] == [1, 4, 8, 12]
    assert report["after"]["loss"] < report["before"]["loss"]
    adapted = read_weights(out / "adapted.pt")
    assert set(adapted["modules"]) == {"completion", "mvs"} and "adapted" in adapted["meta"]
    changed = [k for k, v in adapted["modules"]["mvs"]["state_dict"].items()
               if not torch.equal(v, read_weights(small_weights)["modules"]["mvs"]["state_dict"][k])]
    assert changed, "adaptation left the MVS weights unchanged"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["plugins"]["mvs"] == "spa" and metrics["mapped_keyframes"] > 0 and metrics["frames"] == 30
    assert "abs_rel" in metrics["depth"]
    held_out = {name: run(compose_config([*_run_args(weights), "dataset.start=30"]), tmp_path / name)
                for name, weights in (("before", small_weights), ("after", out / "adapted.pt"))}
    assert all(m["frames"] == 30 and m["mapped_keyframes"] > 0 for m in held_out.values())
    before, after = (held_out[k]["depth"]["abs_rel"] for k in ("before", "after"))
    # measured held-out AbsRel 0.695 -> 0.251 (x0.36) on this sequence; limit x0.7
    assert after < 0.7 * before, (before, after)


def test_adapt_needs_an_adaptable_mvs(capsys, tmp_path):
    assert adapt.main([*TINY, "mvs=planesweep", f"adapt.out={tmp_path}"]) == 2
    assert "cannot adapt" in capsys.readouterr().err


def test_unknown_adaptation_option_is_one_line(small_weights, capsys, tmp_path):
    assert adapt.main([*_run_args(small_weights), "adapt.stepz=3", f"adapt.out={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "adapt.stepz" in err and len(err.splitlines()) == 1


def test_pseudo_labels_are_the_checks_confirmed_depth_of_the_network(small_weights):
    """``SpaMVS.pseudo_label``: the network's depth where the photometric check confirms it,
    0 elsewhere; ``adapt.w_pseudo`` trains on it (its term is in the report)."""
    from smapkit.mapping.runner import build_stage

    cfg = compose_config([*_run_args(small_weights), "mvs.refine=sweep"])
    _, mvs = build_stage(cfg, "mvs")
    _, completer = build_stage(cfg, "completer")
    windows = adapt.collect_windows(compose_config(_run_args(small_weights)))
    window = windows[len(windows) // 2]
    label = mvs.pseudo_label(window, completer)
    assert label.shape == (96, 128) and 0.001 < (label > 0).mean() < 1.0   # untrained: a few pixels confirmed, not all
    assert label.dtype == np.float32 and np.array_equal(label, mvs.predict(window, completer.complete(
        window.reference.image, sparse_depth_map(window.reference.observations, window.reference.camera),
        window.reference.camera)).depth)
    result = mvs.adapt(windows[:3], completer, {"steps": "2", "w_pseudo": "1.0"}, Path(tempfile.mkdtemp()) / "a.pt")
    assert "pseudo" in result["before"] and "pseudo" in result["after"]
