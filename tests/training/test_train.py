"""The training app: tuples from a rendered ScanNet-layout set, resume, validation, exports."""
from __future__ import annotations

import json

import pytest
import torch

from smapkit.core.errors import SmapkitError
from smapkit.training.config import compose_train_config
from smapkit.training.loop import train


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    """Two rendered synthetic scenes (ScanNet export layout), 96x64."""
    from smapkit.world.training import TrainingConfig, write_training_set

    root = tmp_path_factory.mktemp("train_set")
    write_training_set(root / "train", TrainingConfig(scenes=2, frames_per_scene=24, width=96, height=64, seed=3))
    write_training_set(root / "val", TrainingConfig(scenes=1, frames_per_scene=24, width=96, height=64, seed=4))
    return root


def _cfg(tiny_set, out, *extra):
    return compose_train_config([
        "+model=completion", f"data.train={tiny_set / 'train'}", f"data.val={tiny_set / 'val'}",
        "data.height=64", "data.width=96", "data.num_sources=2", "data.workers=0", "data.val_tuples=2",
        "train.batch_size=2", "train.threads=1", "train.log_every=1", "train.val_every=2",
        "train.checkpoint_every=1", f"train.out_dir={out}", *extra])


def test_resumed_training_gives_the_uninterrupted_weights(tiny_set, tmp_path):
    straight = tmp_path / "straight"
    train(_cfg(tiny_set, straight, "train.steps=4"), straight)
    sliced = tmp_path / "sliced"
    train(_cfg(tiny_set, sliced, "train.steps=4", "train.stop_at_step=2"), sliced)
    assert torch.load(sliced / "checkpoint.pt", weights_only=False)["step"] == 2
    train(_cfg(tiny_set, sliced, "train.steps=4"), sliced)
    a = torch.load(straight / "checkpoint.pt", weights_only=False)["modules"]["completion"]
    b = torch.load(sliced / "checkpoint.pt", weights_only=False)["modules"]["completion"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    history = json.loads((straight / "history.json").read_text())
    assert [r["step"] for r in history["val"]] == [2, 4]
    assert {"abs_diff", "abs_rel", "delta_1.25"} <= set(history["val"][-1])
    assert (straight / "weights.pt").is_file() and (straight / "best.pt").is_file()


def test_a_time_budget_stops_with_a_validation_and_the_exports(tiny_set, tmp_path):
    out = tmp_path / "timed"
    train(_cfg(tiny_set, out, "train.steps=50", "train.val_every=100", "train.max_minutes=1e-6"), out)
    ckpt = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 1 and ckpt["trained_s"] > 0
    history = json.loads((out / "history.json").read_text())
    assert [r["step"] for r in history["val"]] == [1]
    assert (out / "weights.pt").is_file() and (out / "best.pt").is_file()


def test_exported_weights_load_into_the_completer(tiny_set, tmp_path):
    import numpy as np

    from smapkit_plugins.networks.plugins import SpaCompleter, SpaCompleterConfig
    from smapkit.core.types import PinholeCamera

    out = tmp_path / "run"
    train(_cfg(tiny_set, out, "train.steps=1"), out)
    completer = SpaCompleter(SpaCompleterConfig(weights=str(out / "weights.pt"), height=64))
    cam = PinholeCamera(120, 80, 70.0, 70.0, 59.5, 39.5)
    sparse = np.zeros((80, 120), np.float32)
    sparse[::9, ::11] = 2.0
    prior = completer.complete(np.full((80, 120, 3), 120, np.uint8), sparse, cam)
    assert prior.depth.shape == (80, 120) and prior.depth.dtype == np.float32 and (prior.depth > 0).all()
    assert len(prior.decoder_features) == 5 and prior.decoder_features[0].shape[-2:] == (64, 96)
    assert [f.shape[-1] for f in prior.decoder_features] == [96, 48, 24, 12, 6]


def test_a_run_initialised_from_weights_scores_them_first(tiny_set, tmp_path):
    """With ``train.init`` the first validation is at step 0, on the initial weights, and a
    second run from the same file scores the same (so best.pt never ends worse than the init)."""
    first = tmp_path / "first"
    train(_cfg(tiny_set, first, "train.steps=2"), first)
    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        train(_cfg(tiny_set, out, "train.steps=2", f"train.init={first / 'weights.pt'}"), out)
        runs.append(json.loads((out / "history.json").read_text())["val"])
    assert [r["step"] for r in runs[0]] == [0, 2]
    assert runs[0][0]["abs_rel"] == runs[1][0]["abs_rel"]
    start = json.loads((first / "history.json").read_text())["val"][-1]
    assert runs[0][0]["abs_rel"] == pytest.approx(start["abs_rel"], rel=1e-5)   # the init file's own score


def test_spa_stage_two_needs_the_stage_one_weights(tiny_set, tmp_path):
    cfg = compose_train_config(["+model=spa", f"data.train={tiny_set / 'train'}"])
    with pytest.raises(SmapkitError, match="completion_weights"):
        train(cfg, tmp_path)


def test_presets_resolve_to_their_base_model():
    cfg = compose_train_config(["+model=spa_dgcv_l002"])
    assert cfg.model_name == "spa" and cfg.model.interval == 0.02 and cfg.model.fuse == "none"
    cfg = compose_train_config(["+model=spa_joint"])
    assert cfg.model_name == "spa" and cfg.model.finetune_completion
    cfg = compose_train_config(["+model=spa_fine"])
    assert cfg.model_name == "spa" and cfg.model.fine_hypotheses == 12 and cfg.model.freeze_coarse


def test_cli_names_an_unknown_model(capsys):
    from smapkit.train import main

    assert main(["+model=nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown model 'nope'" in err[0] and "spa" in err[0]


def test_ablation_presets_train_as_one_multirun_sweep(tiny_set, tmp_path):
    """The paper's ablations are one Hydra sweep (``-m``): each job trains its preset. Keys of the
    presets that the default model lacks take ``++`` (the sweep composes the default first)."""
    from smapkit.train import main
    from smapkit_plugins.networks.checkpoint import read_weights

    stage1 = tmp_path / "stage1"
    train(_cfg(tiny_set, stage1, "train.steps=1"), stage1)
    sweep = tmp_path / "sweep"
    rc = main(["-m", "+model=spa_dgcv_l002,spa_cv_dec5,spa_joint", f"++model.completion_weights={stage1 / 'weights.pt'}",
               f"data.train={tiny_set / 'train'}", "data.val=", "data.height=64", "data.width=96",
               "data.num_sources=2", "data.workers=0", "train.batch_size=1", "train.threads=1", "train.steps=1",
               f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=${hydra.job.num}"])
    assert rc == 0
    blobs = {job: read_weights(sweep / job / "weights.pt")["modules"] for job in ("0", "1", "2")}
    mvs = {job: blob["mvs"]["config"] for job, blob in blobs.items()}
    assert (mvs["0"]["volume"], mvs["0"]["interval"], mvs["0"]["fuse"]) == ("prior", 0.02, "none")
    assert (mvs["1"]["volume"], mvs["1"]["fuse"], mvs["1"]["num_prior_features"]) == ("planes", "decoder", 5)
    # stage 3 (spa_joint) trains the completion network too; stage 2 presets keep it frozen
    before = read_weights(stage1 / "weights.pt")["modules"]["completion"]["state_dict"]
    moved = lambda job: any(not torch.equal(v, before[k])  # noqa: E731
                            for k, v in blobs[job]["completion"]["state_dict"].items() if v.is_floating_point())
    assert moved("2") and not moved("0")


def test_validation_keeps_the_better_batchnorm_statistics(tiny_set, tmp_path):
    out = tmp_path / "run"
    train(_cfg(tiny_set, out, "train.steps=2", "train.bn_recalibration_batches=2"), out)
    last = json.loads((out / "history.json").read_text())["val"][-1]
    other = {"moving averages": "abs_rel_re_estimated", "re-estimated": "abs_rel_moving_averages"}[last["batchnorm"]]
    assert last["abs_rel"] <= last[other]
    off = tmp_path / "off"
    train(_cfg(tiny_set, off, "train.steps=2", "train.bn_recalibration_batches=0"), off)
    assert "batchnorm" not in json.loads((off / "history.json").read_text())["val"][-1]


def _mvs_state(path):
    from smapkit_plugins.networks.checkpoint import read_weights

    return read_weights(path)["modules"]["mvs"]["state_dict"]


def _mvs_run(tiny_set, out, *extra):
    """A model=simplerecon run on the tiny set without validation."""
    train(compose_train_config([
        "+model=simplerecon", f"data.train={tiny_set / 'train'}", "data.val=", "data.height=64", "data.width=96",
        "data.num_sources=2", "data.workers=0", "train.batch_size=2", "train.threads=1", f"train.out_dir={out}",
        *extra]), out)
    return out / "weights.pt"


def test_a_fine_stage_trains_alone_on_top_of_a_file_without_one(tiny_set, tmp_path):
    """``train.init`` from a network without a fine stage, ``model.freeze_coarse``: the coarse
    weights stay the file's, the fresh fine stage learns, and the export holds both."""
    base = _mvs_run(tiny_set, tmp_path / "base", "train.steps=1")
    fine = _mvs_run(tiny_set, tmp_path / "fine", "model.fine_hypotheses=4", "model.freeze_coarse=true",
                    f"train.init={base}", "train.steps=3", "train.lr=1e-2")
    before, after = _mvs_state(base), _mvs_state(fine)
    coarse = [k for k in after if not k.startswith("fine.")]
    assert set(coarse) == set(before)
    assert all(torch.equal(before[k], after[k]) for k in coarse)     # BatchNorm statistics included
    assert after["fine.refine.2.weight"].abs().sum() > 0          # the zero-initialised last layer learned


def test_freezing_the_coarse_network_needs_a_fine_stage(tiny_set, tmp_path):
    cfg = compose_train_config(["+model=simplerecon", "model.freeze_coarse=true", f"data.train={tiny_set / 'train'}"])
    with pytest.raises(SmapkitError, match="fine_hypotheses"):
        train(cfg, tmp_path)


def test_a_preset_warm_starts_from_a_related_network_with_init_partial(tiny_set, tmp_path):
    """An ablation preset (completion features in the decoder) from a SimpleRecon file: a strict
    ``train.init`` refuses it in one line naming ``train.init_partial``; with it, every tensor of
    the file is loaded and the decoder layers that now also read the completion features keep
    the file's weights on their first input channels, zeros on the new ones."""
    base = _mvs_run(tiny_set, tmp_path / "base", "train.steps=1")
    stage1 = tmp_path / "stage1"
    train(_cfg(tiny_set, stage1, "train.steps=1"), stage1)
    preset = ["+model=spa_cv_dec5", f"model.completion_weights={stage1 / 'weights.pt'}", f"data.train={tiny_set / 'train'}",
              "data.val=", "data.height=64", "data.width=96", "data.num_sources=2", "data.workers=0",
              "train.batch_size=2", "train.threads=1", f"train.init={base}", "train.steps=0"]
    with pytest.raises(SmapkitError, match="init_partial"):
        train(compose_train_config([*preset, f"train.out_dir={tmp_path / 'strict'}"]), tmp_path / "strict")
    out = tmp_path / "partial"
    train(compose_train_config([*preset, "train.init_partial=true", f"train.out_dir={out}"]), out)
    before, after = _mvs_state(base), _mvs_state(out / "weights.pt")
    assert set(before) == set(after)
    widened = [k for k in after if after[k].shape != before[k].shape]
    assert widened and all(k.startswith("decoder.") for k in widened)
    for k in after:
        c = before[k].shape[1] if k in widened else None
        assert torch.equal(after[k][:, :c] if c else after[k], before[k])
        if c:
            assert not after[k][:, c:].any()


def test_partial_state_sorts_fitting_widened_and_fresh_tensors():
    from smapkit_plugins.networks.training import partial_state

    own = {"a": torch.zeros(2, 3), "b": torch.zeros(4, 5, 3, 3), "c": torch.zeros(4, 2, 3, 3), "d": torch.zeros(1)}
    file = {"a": torch.ones(2, 3), "b": torch.ones(4, 3, 3, 3), "c": torch.ones(4, 3, 3, 3), "e": torch.ones(1)}
    fitting, widened, fresh = partial_state(own, file)
    assert list(fitting) == ["a"] and list(widened) == ["b"] and fresh == ["c", "d"]   # c narrower: not widened
    assert widened["b"][:, :3].eq(1).all() and widened["b"][:, 3:].eq(0).all()


def test_frozen_batchnorm_trains_the_weights_but_keeps_the_running_statistics(tiny_set, tmp_path):
    """train.frozen_batchnorm: after steps from a file, every BatchNorm running statistic is
    the file's, while convolutions and BatchNorm scales moved; without it the statistics move."""
    start = tmp_path / "start"
    train(_cfg(tiny_set, start, "train.steps=2"), start)
    stats = {}
    for frozen in (True, False):
        out = tmp_path / f"frozen_{frozen}"
        train(_cfg(tiny_set, out, "train.steps=2", f"train.init={start / 'weights.pt'}",
                   f"train.frozen_batchnorm={str(frozen).lower()}"), out)
        stats[frozen] = torch.load(out / "checkpoint.pt", weights_only=False)["modules"]["completion"]
    init = torch.load(start / "weights.pt", weights_only=False)["modules"]["completion"]["state_dict"]
    running = [k for k in init if k.endswith(("running_mean", "running_var"))]
    assert running
    assert all(torch.equal(stats[True][k], init[k]) for k in running)
    assert not all(torch.equal(stats[False][k], init[k]) for k in running)
    norms = {k[:-len("running_mean")] for k in running if k.endswith("running_mean")}   # BatchNorm prefixes
    weights = [k for k in init if k.endswith(".weight")]
    assert any(not torch.equal(stats[True][k], init[k]) for k in weights if k[:-len("weight")] in norms)
    assert any(not torch.equal(stats[True][k], init[k]) for k in weights if k[:-len("weight")] not in norms)


def test_with_a_weight_average_the_exports_are_the_average_and_a_resume_keeps_it(tiny_set, tmp_path):
    """train.ema_decay: weights.pt holds the average, not the live weights of the checkpoint,
    and a run resumed half-way ends with the uninterrupted run's average."""
    straight, sliced = tmp_path / "straight", tmp_path / "sliced"
    train(_cfg(tiny_set, straight, "train.steps=4", "train.ema_decay=0.5"), straight)
    train(_cfg(tiny_set, sliced, "train.steps=4", "train.ema_decay=0.5", "train.stop_at_step=2"), sliced)
    train(_cfg(tiny_set, sliced, "train.steps=4", "train.ema_decay=0.5"), sliced)
    ckpt = torch.load(straight / "checkpoint.pt", weights_only=False)
    exported = torch.load(straight / "weights.pt", weights_only=False)
    name = next(iter(exported["modules"]))
    weights, live, shadow = exported["modules"][name]["state_dict"], ckpt["modules"][name], ckpt["ema"][0]
    floating = [k for k in weights if weights[k].is_floating_point()]
    assert all(torch.equal(weights[k], shadow[k]) for k in floating)
    assert any(not torch.equal(weights[k], live[k]) for k in floating)
    assert exported["meta"]["weight_average_decay"] == 0.5
    resumed = torch.load(sliced / "checkpoint.pt", weights_only=False)["ema"][0]
    assert all(torch.equal(resumed[k], shadow[k]) for k in shadow)
