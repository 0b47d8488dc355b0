"""The training loop of ``python -m smapkit.train`` (:func:`train`) and its parts: batches that
survive a resume, the datasets, the learning-rate schedule, validation, BatchNorm
re-estimation and the history files.

One process or several (``torchrun``): each rank takes its share of every batch and gradients
are averaged over ranks before each step (what DistributedDataParallel does, without its
bucketing); rank 0 validates and writes files. A resumed run reproduces the uninterrupted one
(same seed, CPU).
"""
from __future__ import annotations

import contextlib
import copy
import json
import inspect
import logging
import math
import os
import random
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from smapkit.core.errors import SmapkitError
from smapkit.core.progress import Progress, ProgressOptions
from smapkit.io.atomic import atomic_path, atomic_write_text
from smapkit.training.averaging import WeightAverage

if TYPE_CHECKING:
    from smapkit.training.config import TrainOptions
    from smapkit.training.task import TrainingTask

log = logging.getLogger("smapkit.train")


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
    from smapkit.training.simulation import noise_of
    from smapkit.training.tuples import SampleOptions, TupleDataset, TupleSpec, load_tuples

    d = cfg.data
    spec = TupleSpec(num_sources=d.num_sources, keyframe_distance=d.keyframe_distance, tracker=d.tracker,
                     keyframes=d.keyframes)
    noise = noise_of(d)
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


def enter_training(task: TrainingTask, frozen_batchnorm: bool) -> None:
    """The task's trainable modules in training mode; with ``frozen_batchnorm`` their BatchNorm
    layers stay in eval mode (``train.frozen_batchnorm``)."""
    task.set_training(True)
    for layer in batchnorm_layers(task) if frozen_batchnorm else ():
        layer.eval()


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
    atomic_write_text(out_dir / "history.json", json.dumps(history, indent=1, default=float))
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
    with atomic_path(out_dir / "history.png") as tmp:
        fig.savefig(tmp, dpi=80)
    plt.close(fig)


# ---------------------------------------------------------------------------------- loop
def train(cfg, out_dir: Path) -> dict:
    """Run (or resume) training; returns the last validation metrics (or {})."""
    import torch.distributed as dist

    from omegaconf import OmegaConf

    from smapkit.core.devices import resolve_device
    from smapkit.core.memory import keep_freed_memory
    from smapkit.core.registry import default_registry

    opts: TrainOptions = cfg.train
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    device = resolve_device(opts.device)
    if world > 1:
        if device.type == "cuda":
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if opts.threads > 0:
        torch.set_num_threads(opts.threads)
    keep_freed_memory(large_blocks=True)   # a step frees and re-makes its activations: no page faults for them
    torch.manual_seed(opts.seed)
    np.random.seed(opts.seed)
    random.seed(opts.seed)

    model_name = cfg.model_name
    spec = default_registry().get("model", model_name)
    task: TrainingTask = default_registry().build("model", model_name, OmegaConf.to_object(cfg.model))
    if opts.init:
        path = Path(opts.init).expanduser()
        if opts.init_partial and "partial" not in inspect.signature(task.initialise).parameters:
            raise SmapkitError(f"train.init_partial: model={model_name}'s TrainingTask.initialise takes no "
                               "'partial' argument (docs/architecture.md)")
        loaded = task.initialise(path, partial=True) if opts.init_partial else task.initialise(path)
        log.info("initialised %s from %s", ", ".join(loaded), opts.init)
    for m in task.modules().values():
        m.to(device)
    params = [p for m in task.trainable() for p in m.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=opts.lr, weight_decay=opts.weight_decay)
    clock = {"trained_s": 0.0}     # seconds of training steps, saved in the checkpoint
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, opts, clock["trained_s"]))
    train_set, val_set = make_datasets(cfg, task.single_view)

    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / "checkpoint.pt"
    step, history, best = 0, {"train": [], "val": []}, math.inf
    average = WeightAverage(task.trainable(), opts.ema_decay) if opts.ema_decay > 0 else None
    if opts.resume and ckpt_path.is_file():
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        if ckpt.get("model") != model_name:
            raise SmapkitError(f"{ckpt_path} is a checkpoint of model={ckpt.get('model')}, not {model_name}; "
                               "use another train.out_dir or train.resume=false")
        for name, m in task.modules().items():
            m.load_state_dict(ckpt["modules"][name])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        set_rng_state(ckpt["rng"])
        step, history, best = int(ckpt["step"]), ckpt["history"], float(ckpt["best"])
        clock["trained_s"] = float(ckpt.get("trained_s", 0.0))
        if average is not None and ckpt.get("ema") is not None:
            average.load_state_dict(ckpt["ema"])
        elif average is not None:
            log.warning("%s holds no weight average: train.ema_decay starts one from the resumed weights", ckpt_path)
        log.info("resumed %s at step %d from %s", model_name, step, ckpt_path)

    def save_checkpoint() -> None:
        if rank == 0:
            with atomic_path(ckpt_path) as tmp:
                torch.save({"model": model_name, "step": step, "best": best, "history": history,
                            "modules": {n: m.state_dict() for n, m in task.modules().items()},
                            "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                            "rng": rng_state(), "trained_s": clock["trained_s"],
                            "ema": None if average is None else average.state_dict()}, tmp)

    def meta() -> dict:
        return {"model": model_name, "step": step, "config": OmegaConf.to_container(cfg, resolve=True),
                "weight_average_decay": opts.ema_decay,
                "validation": history["val"][-1] if history["val"] else None,
                "train_scenes": len(train_set.scenes), "train_tuples": len(train_set),
                "wall_s": round(sum(h.get("seconds", 0.0) for h in history["train"]), 1),
                "torch": torch.__version__, "device": str(device)}

    def validate_both_statistics() -> dict:
        """Validation metrics; with re-estimation on, of the better of the moving-average and
        the re-estimated BatchNorm statistics, which the modules keep (``batchnorm`` says which)."""
        metrics = validate(task, val_set, device, cfg.data.val_tuples, opts.batch_size)
        layers = batchnorm_layers(task)
        if opts.bn_recalibration_batches <= 0 or opts.frozen_batchnorm or step == 0 or not layers:
            return metrics
        moving = [copy.deepcopy(m.state_dict()) for m in layers]
        recalibrate_batchnorm(task, train_set, device, opts.bn_recalibration_batches, opts.batch_size)
        again = validate(task, val_set, device, cfg.data.val_tuples, opts.batch_size)
        log.info("val step %d: BatchNorm moving averages AbsRel %.4f, re-estimated %.4f", step,
                 metrics["abs_rel"], again["abs_rel"])
        if again["abs_rel"] < metrics["abs_rel"]:
            return again | {"batchnorm": "re-estimated", "abs_rel_moving_averages": metrics["abs_rel"]}
        for m, state in zip(layers, moving):
            m.load_state_dict(state)
        return metrics | {"batchnorm": "moving averages", "abs_rel_re_estimated": again["abs_rel"]}

    def averaged():
        """The weights to validate and export: the average with ``train.ema_decay``."""
        return average.applied() if average is not None else contextlib.nullcontext()

    def run_validation() -> None:
        if rank != 0 or val_set is None or len(val_set) == 0:
            return
        with averaged():
            validate_and_export()

    def validate_and_export() -> None:
        nonlocal best
        metrics = validate_both_statistics()
        metrics["step"] = step
        history["val"].append(metrics)
        log.info("val step %d: AbsDiff %.4f AbsRel %.4f d<1.25 %.3f", step, metrics["abs_diff"],
                 metrics["abs_rel"], metrics["delta_1.25"])
        task.export(out_dir / "weights.pt", meta())
        if metrics["abs_rel"] < best:
            best = metrics["abs_rel"]
            task.export(out_dir / "best.pt", meta())
        write_history(out_dir, history)

    sampler = BatchKeys(len(train_set), opts.batch_size, opts.seed, step, opts.steps, rank, world)
    loader = torch.utils.data.DataLoader(train_set, batch_sampler=sampler, num_workers=cfg.data.workers,
                                         collate_fn=collate, persistent_workers=False)
    log.info("training %s (%s) on %s: %d tuples, %d trainable parameters, steps %d -> %d, batch %d x %d",
             model_name, spec.description, device, len(train_set), sum(p.numel() for p in params), step,
             opts.steps, opts.batch_size, world)
    if step == 0 and opts.init:
        run_validation()      # the initial weights' score: best.pt is never worse than them
    bad = 0
    window_t0, window_start, sums = time.perf_counter(), step, {}
    enter_training(task, opts.frozen_batchnorm)
    shown = cfg.get("progress") or ProgressOptions()
    progress = Progress(opts.steps, f"training {model_name}", "step", shown.interval_s,
                        enabled=shown.enabled and rank == 0, initial=step)
    tick = time.perf_counter()
    for batch in loader:
        batch = to_device(batch, device)
        losses = task.loss(batch)
        loss = losses["loss"]
        optimizer.zero_grad(set_to_none=True)
        if not torch.isfinite(loss):
            bad += 1
            log.warning("step %d: non-finite loss %s, step skipped (%d in a row)", step, float(loss), bad)
            if bad >= opts.max_bad_steps:
                raise SmapkitError(f"training stopped: {bad} non-finite losses in a row at step {step} "
                                   "(lower train.lr, or check the data)")
            scheduler.step()
            step += 1
            progress.update()
            continue
        bad = 0
        loss.backward()
        if world > 1:
            for p in params:
                if p.grad is not None:
                    dist.all_reduce(p.grad)
                    p.grad /= world
        if opts.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, opts.grad_clip)
        optimizer.step()
        if average is not None:
            average.update()
        scheduler.step()
        step += 1
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach() if torch.is_tensor(v) else v)
        progress.update(loss=sums["loss"] / (step - window_start))  # the mean since the last log line
        clock["trained_s"] += time.perf_counter() - tick
        out_of_time = opts.max_minutes > 0 and _all_ranks_max(clock["trained_s"], world, device) >= 60.0 * opts.max_minutes
        if step % opts.log_every == 0 or step == opts.steps or out_of_time:
            seconds = time.perf_counter() - window_t0
            n = step - window_start
            row = {"step": step, "seconds": round(seconds, 2), "lr": scheduler.get_last_lr()[0],
                   **{k: v / n for k, v in sums.items()}}
            history["train"].append(row)
            rate = n / max(seconds, 1e-9)
            log.info("step %d/%d loss %.4f (%s) %.2f steps/s, ETA %.0f min", step, opts.steps, row["loss"],
                     ", ".join(f"{k} {v:.4f}" for k, v in row.items() if k not in ("step", "seconds", "lr", "loss")),
                     rate, (opts.steps - step) / max(rate, 1e-9) / 60)
            window_t0, window_start, sums = time.perf_counter(), step, {}
        if step % opts.val_every == 0 or step == opts.steps or out_of_time:
            run_validation()
            enter_training(task, opts.frozen_batchnorm)
        if step % opts.checkpoint_every == 0 or step == opts.steps:
            save_checkpoint()
        if opts.stop_at_step is not None and step >= opts.stop_at_step:
            log.info("stopping at step %d as asked (train.stop_at_step); rerun to resume", step)
            break
        if out_of_time:
            log.info("stopping at step %d: the time budget of %.1f minutes is spent (train.max_minutes)",
                     step, opts.max_minutes)
            break
        tick = time.perf_counter()
    progress.close()
    if rank == 0:
        save_checkpoint()
        if not history["val"] or history["val"][-1]["step"] != step:
            with averaged():
                task.export(out_dir / "weights.pt", meta())
        write_history(out_dir, history)
    if world > 1:
        dist.destroy_process_group()
    return history["val"][-1] if history["val"] else {}


def _all_ranks_max(value: float, world: int, device: torch.device) -> float:
    """``value``, the largest over the ranks in a multi-process run (so all stop together)."""
    if world <= 1:
        return value
    import torch.distributed as dist

    t = torch.tensor([value], dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return float(t)
