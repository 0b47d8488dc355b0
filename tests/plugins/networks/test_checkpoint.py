"""Where weights files are looked for, and the one line a missing one gets."""
from __future__ import annotations

import pytest

from smapkit.core.errors import SmapkitError
from smapkit_plugins.networks.checkpoint import WEIGHTS_DIR, resolve_weights


def test_shipped_and_relative_names_resolve_under_the_weights_folder(tmp_path):
    assert resolve_weights("shipped", "spa.pt", "mvs=spa") == WEIGHTS_DIR / "spa.pt"
    own = tmp_path / "mine.pt"
    own.write_bytes(b"x")
    assert resolve_weights(str(own), "spa.pt", "mvs=spa") == own   # a user's file is taken as given


def test_a_missing_ablation_preset_says_how_to_train_it(tmp_path, monkeypatch):
    from smapkit_plugins.networks import checkpoint

    monkeypatch.setattr(checkpoint, "WEIGHTS_DIR", tmp_path)   # a checkout whose presets are not trained
    with pytest.raises(SmapkitError) as err:
        resolve_weights("ablations/spa_cv_dec5.pt", "spa.pt", "mvs=spa")
    message = str(err.value)
    assert str(tmp_path / "ablations" / "spa_cv_dec5.pt") in message
    assert "ablation_weights.py --presets spa_cv_dec5" in message and "+model=spa_cv_dec5" in message
    assert "mvs.weights=PATH" in message and "\n" not in message


def test_a_missing_file_of_the_user_is_named(tmp_path):
    with pytest.raises(SmapkitError, match=f"completer=spa: weights file {tmp_path / 'none.pt'} not found"):
        resolve_weights(str(tmp_path / "none.pt"), "spa.pt", "completer=spa")


def test_a_joint_runs_coarse_network_loads_where_the_coarse_file_did(tmp_path):
    import torch

    from smapkit_plugins.networks.checkpoint import build_module, coarse_network, save_weights
    from smapkit_plugins.networks.completion import CompletionNet
    from smapkit_plugins.networks.mvs import MVSNet, MVSNetConfig

    torch.manual_seed(0)
    completion = CompletionNet()
    spa = dict(volume="prior", fuse="decoder", prior_residual=True, prior_feature_channels=completion.feature_channels)
    save_weights(tmp_path / "base.pt", {"completion": completion, "mvs": MVSNet(MVSNetConfig(**spa))})
    joint = MVSNet(MVSNetConfig(**spa, fine_hypotheses=5))
    save_weights(tmp_path / "joint.pt", {"completion": CompletionNet(), "mvs": joint}, meta={"step": 7})
    n = coarse_network(tmp_path / "joint.pt", tmp_path / "base.pt", tmp_path / "out.pt")
    out = build_module(tmp_path / "out.pt", "mvs", MVSNet, MVSNetConfig, "mvs=spa")
    assert out.cfg.fine_hypotheses == 0 and n == len(out.state_dict())
    assert all(torch.equal(v, joint.state_dict()[k]) for k, v in out.state_dict().items())   # the joint run's coarse net
    kept = build_module(tmp_path / "out.pt", "completion", CompletionNet, type(completion.cfg), "completer=spa")
    assert all(torch.equal(v, completion.state_dict()[k]) for k, v in kept.state_dict().items())   # the base's completion
    with pytest.raises(SmapkitError, match="tensors differ"):   # a different architecture is refused, not mixed
        save_weights(tmp_path / "other.pt", {"mvs": MVSNet(MVSNetConfig())})
        coarse_network(tmp_path / "other.pt", tmp_path / "base.pt", tmp_path / "bad.pt")
