"""``python -m smapkit.train +model=NAME [overrides]``: train a network on posed RGB-D tuples.

A generic loop (Hydra app, primary config ``conf/train.yaml``): the model comes from an
installed ``smapkit.models`` entry point whose target builds a :class:`TrainingTask` (the
network plugin supplies its modules and loss; this app supplies data, optimisation,
checkpoints, validation and multi-process training), so a third-party network trains with
the same app. Data are tuples chosen by the run-time keyframe rules from any dataset whose
loader has random access (:mod:`smapkit.training.tuples`): the synthetic world's training export
(``python -m smapkit.world.training``), ScanNet exports, a user's posed RGB-D folder.

Outputs in ``train.out_dir`` (default: the Hydra run folder): ``checkpoint.pt`` (modules,
optimizer, scheduler, step, RNG states; written atomically every ``checkpoint_every``
steps), ``weights.pt`` (latest export, what the plugins load), ``best.pt`` (best validation
AbsRel), ``history.json`` and ``history.png`` (loss and validation curves). Rerunning with
the same ``train.out_dir`` resumes from ``checkpoint.pt``; a resumed run reproduces the
uninterrupted one (same seed, CPU).

Multi-process (``torchrun --nproc_per_node=N -m smapkit.train ...``): each rank takes its
share of every batch and gradients are averaged over ranks before each step (what
DistributedDataParallel does, without its bucketing); rank 0 validates and writes files.
"""
from __future__ import annotations

import copy
import logging
import math
import os
import random
import sys
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional

import numpy as np
import torch
from omegaconf import MISSING

from smapkit.core.errors import SmapkitError
from smapkit.core.progress import Progress, ProgressOptions
from smapkit.training.loop import (BatchKeys, atomic_save, batchnorm_layers, collate, lr_factor, make_datasets,
                                    recalibrate_batchnorm, rng_state, set_rng_state, to_device, validate,
                                    write_history)

log = logging.getLogger("smapkit.train")

PRIMARY_CONFIG = "train"


class TrainingTask(ABC):
    """What a network plugin gives the training app.

    ``single_view``: samples carry only the reference view (a single-view network).
    A batch is a dict of tensors: ``images`` (B, V, 3, H, W) RGB in [0, 1] (view 0 the
    reference), ``depth`` (B, V, 1, H, W) metres, ``K`` (B, 4, 4), ``world_T_cam``
    (B, V, 4, 4) relative to the reference, ``sparse`` (B, 1, H, W) metres.
    """

    single_view: bool = False

    @abstractmethod
    def modules(self) -> dict[str, torch.nn.Module]:
        """Every module with state (checkpointed), by name."""

    def trainable(self) -> list[torch.nn.Module]:
        """The modules the optimizer updates (others stay frozen, in eval mode)."""
        return list(self.modules().values())

    @abstractmethod
    def loss(self, batch: dict) -> dict[str, torch.Tensor]:
        """``{"loss": scalar to minimise, other named terms (detached) ...}``."""

    @abstractmethod
    def predict(self, batch: dict) -> torch.Tensor:
        """Depth of the reference, (B, 1, H, W) metres (validation)."""

    @abstractmethod
    def export(self, path: Path, meta: dict) -> None:
        """Write the weights file the run-time plugins load."""

    @abstractmethod
    def initialise(self, path: Path) -> list[str]:
        """Load the modules a weights file holds (by name); returns the names loaded."""

    def set_training(self, training: bool) -> None:
        trainable = {id(m) for m in self.trainable()}
        for module in self.modules().values():
            module.train(training and id(module) in trainable)


@dataclass
class TrainData:
    """Where tuples come from and how samples are made."""

    dataset: str = "scannet"
    """Loader of each scene folder (any smapkit dataset with random access)."""
    train: str = "~/.cache/smapkit/training/train"
    """Folder of training scenes (or one scene)."""
    val: str = "~/.cache/smapkit/training/val"
    """Folder of held-out validation scenes ("" = none)."""
    max_scenes: Optional[int] = None
    train_loader: Dict[str, Any] = field(default_factory=dict)
    """More settings of every training scene's loader, e.g. ``{start: 0, max_frames: 90}``: a
    time split of a real recording, whose later frames then stay unseen for testing."""
    val_loader: Dict[str, Any] = field(default_factory=dict)
    """The same for the validation scenes."""
    height: int = 192
    width: int = 256
    num_sources: int = 7
    keyframe_distance: float = 0.1
    train_sources: int = 0
    """Sources per training sample: the first N of the tuple's (0: all num_sources); fewer
    sources make CPU training cheaper, inference still uses every source of the window."""
    val_tuples: int = 48
    """Validation tuples (a fixed subset of the val scenes)."""
    augment: bool = True
    workers: int = 1
    """DataLoader worker processes (0: load in the training process)."""
    num_points: int = 250
    sigma_f: float = 0.1
    sigma_c: float = 0.1
    sigma_R: float = 0.01
    sigma_t: float = 0.005
    sigma_d: float = 0.45
    sigma_uv: float = 3.0
    pose_sigma_t: float = 0.0
    """Error of the training sources' poses the network sees, metres per axis relative to the
    reference (a real tracker's; the losses use the exact poses). 0: exact."""
    pose_sigma_deg: float = 0.0
    """The same in orientation, degrees per axis."""
    val_pose_error: bool = False
    """Validate with the same pose error (default: exact poses, comparable across runs)."""


@dataclass
class TrainOptions:
    """Optimisation, checkpoints and validation."""

    steps: int = 20000
    batch_size: int = 4
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 200
    final_lr_fraction: float = 0.1
    """Cosine decay from lr to lr * this at the last step."""
    grad_clip: float = 5.0
    log_every: int = 20
    checkpoint_every: int = 100
    val_every: int = 500
    out_dir: str = ""
    """Checkpoint folder ("" = the Hydra run folder); an existing checkpoint there is resumed."""
    resume: bool = True
    init: str = ""
    """Weights file whose modules initialise the model (e.g. stage 2 for stage 3)."""
    device: str = "auto"
    threads: int = 0
    """torch intra-op threads (0: torch's default)."""
    seed: int = 0
    stop_at_step: Optional[int] = None
    """Stop with a checkpoint after this step (time-sliced jobs); rerun to resume."""
    max_minutes: float = 0.0
    """A time budget (0 = none): stop with a validation, a checkpoint and the exports once this
    many minutes of training steps (validations not counted) have run, and let the cosine
    schedule end there (or at ``steps``, whichever comes first). For a lent machine of unknown
    speed (``python -m smapkit.training.device``); a resumed run goes on from the time already
    spent, so a time-limited run is not bit-reproducible."""
    max_bad_steps: int = 20
    """Consecutive non-finite losses that stop the run."""
    bn_recalibration_batches: int = 50
    """At each validation, also re-estimate the BatchNorm running statistics of the trainable
    modules on this many fixed training batches and keep whichever statistics (moving
    averages or re-estimated) validate better (0 = off). The moving averages lag the weights
    mid-schedule and made validation jump; at the end of a cosine schedule they are slightly
    better than the re-estimate from augmented batches (weights/README.md)."""


@dataclass
class TrainConfig:
    model: Any = MISSING
    data: TrainData = field(default_factory=TrainData)
    train: TrainOptions = field(default_factory=TrainOptions)
    progress: ProgressOptions = field(default_factory=ProgressOptions)
    """Steps, loss and ETA: a bar on a terminal, else a log line every ``interval_s`` (rank 0)."""


def train(cfg, out_dir: Path) -> dict:
    """Run (or resume) training; returns the last validation metrics (or {})."""
    import torch.distributed as dist

    from smapkit.core.devices import resolve_device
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
    torch.manual_seed(opts.seed)
    np.random.seed(opts.seed)
    random.seed(opts.seed)

    model_name = cfg.model_name
    spec = default_registry().get("model", model_name)
    from omegaconf import OmegaConf

    task: TrainingTask = default_registry().build("model", model_name, OmegaConf.to_object(cfg.model))
    if opts.init:
        loaded = task.initialise(Path(opts.init).expanduser())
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
        log.info("resumed %s at step %d from %s", model_name, step, ckpt_path)

    def save_checkpoint() -> None:
        if rank == 0:
            atomic_save({"model": model_name, "step": step, "best": best, "history": history,
                          "modules": {n: m.state_dict() for n, m in task.modules().items()},
                          "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                          "rng": rng_state(), "trained_s": clock["trained_s"]}, ckpt_path)

    def meta() -> dict:
        from omegaconf import OmegaConf as OC

        return {"model": model_name, "step": step, "config": OC.to_container(cfg, resolve=True),
                "validation": history["val"][-1] if history["val"] else None,
                "train_scenes": len(train_set.scenes), "train_tuples": len(train_set),
                "wall_s": round(sum(h.get("seconds", 0.0) for h in history["train"]), 1),
                "torch": torch.__version__, "device": str(device)}

    def validate_both_statistics() -> dict:
        """Validation metrics; with re-estimation on, of the better of the moving-average and
        the re-estimated BatchNorm statistics, which the modules keep (``batchnorm`` says which)."""
        metrics = validate(task, val_set, device, cfg.data.val_tuples, opts.batch_size)
        layers = batchnorm_layers(task)
        if opts.bn_recalibration_batches <= 0 or step == 0 or not layers:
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

    def run_validation() -> None:
        nonlocal best
        if rank != 0 or val_set is None or len(val_set) == 0:
            return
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
    task.set_training(True)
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
            task.set_training(True)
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


# ------------------------------------------------------------------------------------ CLI
def register_train_schema() -> list[str]:
    """Put the training schema and every installed model config into Hydra's ConfigStore;
    returns the model names."""
    from hydra.core.config_store import ConfigStore

    from smapkit.core.registry import default_registry

    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    specs = default_registry().specs("model")
    for name, spec in specs.items():
        cs.store(group="model", name=name, node=spec.config)
    return sorted(specs)


def _model_choice(argv: list[str]) -> str | None:
    for a in argv:
        if a.lstrip("+").startswith("model="):
            return a.split("=", 1)[1]
    return None


def compose_train_config(overrides: list[str] = ()):
    """The training config outside the CLI (tests, notebooks), with ``model_name`` resolved."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from smapkit.mapping.config import CONF_DIR

    names = register_train_schema()
    overrides = [o[1:] if o.startswith("+model=") else o for o in overrides]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose(config_name=PRIMARY_CONFIG, overrides=overrides)
    OmegaConf.set_struct(cfg, False)
    cfg.model_name = _base_model(_model_choice(overrides) or "completion", names)
    return cfg


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    argv = [a[1:] if a.startswith("+model=") else a for a in argv]
    from smapkit.mapping.config import CONF_DIR

    names = register_train_schema()
    choice = _model_choice(argv)
    presets = sorted(p.stem for p in (Path(CONF_DIR) / "model").glob("*.yaml"))
    for one in (choice.split(",") if choice is not None else []):  # a sweep lists several (-m)
        if one not in names and one not in presets:
            print(f"smapkit.train: error: unknown model '{one}'; available: {', '.join(names + presets)}",
                  file=sys.stderr)
            return 2

    import hydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    status = {"code": 0}

    @hydra.main(config_path=str(CONF_DIR), config_name=PRIMARY_CONFIG, version_base=None)
    def app(cfg) -> None:
        out = Path(cfg.train.out_dir).expanduser() if cfg.train.out_dir else Path(HydraConfig.get().runtime.output_dir)
        runtime_choice = HydraConfig.get().runtime.choices.get("model")
        OmegaConf.set_struct(cfg, False)
        cfg.model_name = _base_model(runtime_choice, names)
        try:
            train(cfg, out)
        except SmapkitError as exc:
            print(f"smapkit.train: error: {exc}", file=sys.stderr)
            status["code"] = 2
            return
        print(f"smapkit.train: weights in {out / 'weights.pt'}")

    sys.argv = [sys.argv[0]] + argv
    app()
    return status["code"]


def _base_model(choice: str, names: list[str]) -> str:
    """The installed model a preset builds on (a preset ``spa_lambda002`` names its base in
    ``model_base``; presets named after a model are that model)."""
    if choice in names:
        return choice
    from omegaconf import OmegaConf

    from smapkit.mapping.config import CONF_DIR

    preset = OmegaConf.load(Path(CONF_DIR) / "model" / f"{choice}.yaml")
    base = preset.get("defaults", [None])[0]
    if base not in names:
        raise SmapkitError(f"model preset {choice} must start with `defaults: [<model>]` naming one of {names}")
    return base


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    sys.exit(main())
