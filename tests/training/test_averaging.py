"""The weight average of ``train.ema_decay`` (``smapkit.training.averaging``)."""
from __future__ import annotations

import pytest
import torch

from smapkit.training.averaging import WeightAverage


def _net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Conv2d(1, 2, 3), torch.nn.BatchNorm2d(2))


def test_the_average_follows_the_formula_and_counters_follow_the_live_weights():
    net = _net()
    start = {k: v.clone() for k, v in net.state_dict().items()}
    avg = WeightAverage([net], decay=0.75)
    with torch.no_grad():
        net[0].weight.add_(1.0)
    net[1].num_batches_tracked += 3
    avg.update()
    shadow = avg.state_dict()[0]
    assert torch.allclose(shadow["0.weight"], start["0.weight"] + 0.25)
    assert int(shadow["1.num_batches_tracked"]) == 3


def test_applied_swaps_the_average_in_and_the_live_weights_back():
    net = _net()
    avg = WeightAverage([net], decay=0.5)
    with torch.no_grad():
        net[0].weight.add_(2.0)
    avg.update()
    live = net[0].weight.detach().clone()
    with avg.applied():
        assert torch.allclose(net[0].weight, live - 1.0)
        net[1].running_mean.fill_(7.0)          # e.g. BatchNorm statistics re-estimated for validation
    assert torch.equal(net[0].weight, live)
    assert torch.all(avg.state_dict()[0]["1.running_mean"] == 7.0)
    assert not torch.all(net[1].running_mean == 7.0)


def test_a_decay_outside_zero_one_is_refused():
    with pytest.raises(ValueError, match="train.ema_decay"):
        WeightAverage([_net()], decay=1.0)
