"""The MVS training tasks' losses (plugins/networks/training.py)."""
from __future__ import annotations

import pytest
import torch

from smapkit_plugins.networks.losses import mvs_loss
from smapkit_plugins.networks.training import SimpleReconTask, SimpleReconTaskConfig


def _task(**kw) -> SimpleReconTask:
    torch.manual_seed(0)
    return SimpleReconTask(SimpleReconTaskConfig(num_hypotheses=16, fine_hypotheses=4, **kw))


def test_the_coarse_weight_adds_the_coarse_outputs_own_loss_to_a_jointly_trained_fine_stage(batch):
    plain, weighted = _task(), _task(w_coarse=0.5)
    weighted.net.load_state_dict(plain.net.state_dict())
    plain.net.eval(), weighted.net.eval()
    with torch.no_grad():
        base, both = plain.loss(batch), weighted.loss(batch)
        depths = plain.net(batch["images"], batch["K"], batch["world_T_cam"]).depths
        coarse = mvs_loss(depths[:-1], batch["depth"][:, 0], batch["K"], batch["depth"][:, 1:],
                          batch["world_T_cam"])["loss"]
    assert "coarse" not in base and float(both["coarse"]) == pytest.approx(float(coarse), rel=1e-5)
    assert float(both["loss"]) == pytest.approx(float(base["loss"]) + 0.5 * float(coarse), rel=1e-5)
    assert float(coarse) > 0


def test_a_frozen_coarse_network_gets_no_coarse_term(batch):
    task = _task(w_coarse=0.5, freeze_coarse=True)
    task.net.eval()
    with torch.no_grad():
        assert "coarse" not in task.loss(batch)
