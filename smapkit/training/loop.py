"""The parts of the training loop (:mod:`smapkit.train`) that are not the loop itself:
batches that survive a resume, the datasets, the learning-rate schedule, validation,
BatchNorm re-estimation, atomic saves and the history files."""
from __future__ import annotations

import json
import math
import random
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from smapkit.train import TrainingTask, TrainOptions


# ----------------------------------------------------------------------------------- data
class BatchKeys(torch.utils.data.Sampler):
    """Batches of ``(sample index, sample seed)`` from ``start_step`` on: epoch ``e`` visits the
    samples in the order of ``default_rng([seed, e])``; the seed of a sample is its global
    position, so any step's batch is the same in a fresh and a resumed run."""

    def __init__(self, n: int, batch: int, seed: int, start_step: int, steps: int, rank: int = 0,
                 world: int = 1) -> None:
        self.n, self.batch, self.seed, self.start, self.steps = n, batch, seed, start_step, steps
        self.rank, self.world = rank, world

    def __len__(self) -> int:
        return max(0, self.steps - self.start)

    def __iter__(self):
        per_epoch = max(1, self.n // (self.batch * self.world))
        for step in range(self.start, self.steps):
            epoch, k = divmod(step, per_epoch)
            order = np.random.default_rng([self.seed, epoch]).permutation(self.n)
            first = k * self.batch * self.world + self.rank * self.batch
            pos = step * self.batch * self.world + self.rank * self.batch
            yield [(int(order[(first + j) % self.n]), pos + j) for j in range(self.batch)]


def collate(items: list[dict]) -> dict:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def make_datasets(cfg, single_view: bool):
    from smapkit.training.simulation import SparseNoise
    from smapkit.training.tuples import SampleOptions, TupleDataset, TupleSpec, load_tuples

    d = cfg.data
    spec = TupleSpec(num_sources=d.num_sources, keyframe_distance=d.keyframe_distance)
    noise = SparseNoise(num_points=d.num_points, sigma_f=d.sigma_f, sigma_c=d.sigma_c, sigma_R=d.sigma_R,
                        sigma_t=d.sigma_t, sigma_d=d.sigma_d, sigma_uv=d.sigma_uv)
    pose_error = dict(pose_sigma_t=d.pose_sigma_t, pose_sigma_deg=d.pose_sigma_deg)
    train_opts = SampleOptions(height=d.height, width=d.width, noise=noise, augment=d.augment,
                               max_sources=d.train_sources, **pose_error)
    val_opts = SampleOptions(height=d.height, width=d.width, noise=noise, augment=False,
                             **(pose_error if d.val_pose_error else {}))
    train = TupleDataset(d.dataset, load_tuples(d.dataset, d.train, spec, d.max_scenes, dict(d.train_loader)),
                         train_opts, single_view)
    val = None
    if d.val:
        val = TupleDataset(d.dataset, load_tuples(d.dataset, d.val, spec, loader=dict(d.val_loader)), val_opts,
                           single_view)
    return train, val


# ------------------------------------------------------------------------------ training
def lr_factor(step: int, opts: TrainOptions, trained_s: float = 0.0) -> float:
    """Linear warm-up over ``warmup_steps``, then a cosine to ``final_lr_fraction`` at the last
    step or, with ``max_minutes``, at the end of the time budget if that comes first
    (``trained_s``: seconds of training so far)."""
    if step < opts.warmup_steps:
        return (step + 1) / max(1, opts.warmup_steps)
    t = (step - opts.warmup_steps) / max(1, opts.steps - opts.warmup_steps)
    if opts.max_minutes > 0:
        t = max(t, trained_s / (60.0 * opts.max_minutes))
    return opts.final_lr_fraction + (1 - opts.final_lr_fraction) * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def validate(task: TrainingTask, val, device: torch.device, limit: int, batch: int) -> dict:
    """Mean depth metrics of the task's predictions on the first ``limit`` val samples
    (fixed order and sparse-point seeds)."""
    from smapkit.evaluation.depth import DepthAccumulator

    acc = DepthAccumulator()
    n = min(limit, len(val))
    order = np.random.default_rng(12345).permutation(len(val))[:n]
    task.set_training(False)
    with torch.no_grad():
        for i in range(0, n, batch):
            items = [val[(int(j), 10_000_000 + int(j))] for j in order[i:i + batch]]
            b = to_device(collate(items), device)
            pred = task.predict(b).float().cpu().numpy()
            for p, g in zip(pred[:, 0], b["depth"][:, 0, 0].cpu().numpy()):
                acc.add(p, g)
    return acc.result()


def batchnorm_layers(task: TrainingTask) -> list[torch.nn.Module]:
    return [m for module in task.trainable() for m in module.modules()
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and m.track_running_stats]


def recalibrate_batchnorm(task: TrainingTask, train_set, device: torch.device, batches: int, batch: int) -> int:
    """Reset the BatchNorm running statistics of the task's trainable modules and re-estimate
    them as plain averages over ``batches`` fixed training batches (forward passes in train
    mode, no gradient); returns the BatchNorm layers reset (0 when there are none)."""
    layers = batchnorm_layers(task)
    n = min(max(batches, 0) * batch, len(train_set))
    if not layers or n < 1:
        return 0
    momenta = [m.momentum for m in layers]
    for m in layers:
        m.reset_running_stats()
        m.momentum = None                       # cumulative average over the batches
    order = np.random.default_rng(54321).permutation(len(train_set))[:n]
    task.set_training(True)
    with torch.no_grad():
        for i in range(0, n, batch):
            items = [train_set[(int(j), 20_000_000 + int(j))] for j in order[i:i + batch]]
            task.predict(to_device(collate(items), device))
    for m, momentum in zip(layers, momenta):
        m.momentum = momentum
    return len(layers)


def write_history(out_dir: Path, history: dict) -> None:
    """``history.json`` and, with matplotlib, ``history.png`` (training loss, validation AbsRel)."""
    tmp = out_dir / "history.json.tmp"
    tmp.write_text(json.dumps(history, indent=1, default=float))
    tmp.replace(out_dir / "history.json")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    if history["train"]:
        axes[0].plot([r["step"] for r in history["train"]], [r["loss"] for r in history["train"]])
    axes[0].set(title="training loss", xlabel="step", yscale="log")
    if history["val"]:
        axes[1].plot([r["step"] for r in history["val"]], [r["abs_rel"] for r in history["val"]], "o-")
    axes[1].set(title="validation AbsRel", xlabel="step")
    fig.tight_layout()
    fig.savefig(out_dir / "history.png", dpi=80)
    plt.close(fig)
