"""The training loop's parts: resumable batches, the schedule, BatchNorm re-estimation."""
from __future__ import annotations

import pytest
import torch

from smapkit.training.config import TrainOptions
from smapkit.training.loop import BatchKeys, lr_factor, recalibrate_batchnorm


def test_batches_are_the_same_after_a_resume():
    full = list(BatchKeys(10, 3, seed=1, start_step=0, steps=6))
    resumed = list(BatchKeys(10, 3, seed=1, start_step=4, steps=6))
    assert resumed == full[4:]
    assert all(len(b) == 3 for b in full) and len({k for b in full for k, _ in b}) > 3


def test_the_schedule_warms_up_then_decays_to_its_final_fraction():
    opts = TrainOptions(steps=100, warmup_steps=10, final_lr_fraction=0.1)
    assert lr_factor(0, opts) == pytest.approx(0.1)
    assert lr_factor(10, opts) == pytest.approx(1.0)
    assert lr_factor(55, opts) == pytest.approx(0.55)
    assert lr_factor(100, opts) == pytest.approx(0.1)


def test_a_time_budget_ends_the_cosine_at_whichever_comes_first():
    timed = TrainOptions(steps=100, warmup_steps=10, final_lr_fraction=0.1, max_minutes=2.0)
    assert lr_factor(5, timed, trained_s=119.0) == pytest.approx(0.6)      # still warming up
    assert lr_factor(12, timed, trained_s=60.0) == pytest.approx(0.55)     # half the time spent
    assert lr_factor(12, timed, trained_s=120.0) == pytest.approx(0.1)
    assert lr_factor(100, timed, trained_s=1.0) == pytest.approx(0.1)      # the step cap came first
    assert lr_factor(12, timed, trained_s=0.0) == pytest.approx(lr_factor(12, TrainOptions(
        steps=100, warmup_steps=10, final_lr_fraction=0.1)))


class _BatchNormTask:
    """A task whose one trainable module is a BatchNorm over the reference image's channels."""

    single_view = True

    def __init__(self) -> None:
        self.bn = torch.nn.BatchNorm2d(3)

    def trainable(self):
        return [self.bn]

    def set_training(self, training: bool) -> None:
        self.bn.train(training)

    def predict(self, batch):
        return self.bn(batch["images"][:, 0]).mean(1, keepdim=True)


def test_batchnorm_statistics_are_re_estimated_as_the_mean_of_the_batches():
    gen = torch.Generator().manual_seed(0)
    samples = [{"images": torch.rand(1, 3, 4, 5, generator=gen) * (1 + i)} for i in range(6)]
    train_set = {(j, 20_000_000 + j): s for j, s in enumerate(samples)}
    task = _BatchNormTask()
    task.bn.running_mean.fill_(100.0)         # stale statistics of earlier weights
    momentum = task.bn.momentum
    assert recalibrate_batchnorm(task, train_set, torch.device("cpu"), batches=3, batch=2) == 1
    expected = torch.stack([s["images"][0].mean((1, 2)) for s in samples]).mean(0)
    assert torch.allclose(task.bn.running_mean, expected, atol=1e-5)
    assert task.bn.momentum == momentum
    assert recalibrate_batchnorm(task, train_set, torch.device("cpu"), batches=0, batch=2) == 0
