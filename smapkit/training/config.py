"""The training app's config: the schema (``data``, ``train``, ``progress``; ``model`` is the
chosen model's config), its registration in Hydra's ConfigStore with every installed model,
and :func:`compose_train_config` for tests and notebooks. The primary config is
``conf/train.yaml``; model presets are in ``conf/model/``."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional

from omegaconf import MISSING

from smapkit.core.errors import SmapkitError
from smapkit.core.progress import ProgressOptions
from smapkit.training.simulation import SparseNoise

PRIMARY_CONFIG = "train"


@dataclass
class TrainData(SparseNoise):
    """Where tuples come from and how samples are made; the reference's sparse points are drawn
    with the :class:`~smapkit.training.simulation.SparseNoise` fields (``data.num_points``,
    ``data.sigma_d``, ...; defaults: the paper's)."""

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
    tracker: str = "groundtruth"
    """The tracker whose keyframes (every ``keyframe_distance``) and landmarks make the tuples."""
    keyframes: str = "penalty"
    """The keyframe selector that picks each tuple's ``num_sources`` sources."""
    train_sources: int = 0
    """Sources per training sample: the first N of the tuple's (0: all num_sources); fewer
    sources make CPU training cheaper, inference still uses every source of the window."""
    val_tuples: int = 48
    """Validation tuples (a fixed subset of the val scenes)."""
    augment: bool = True
    workers: int = 1
    """DataLoader worker processes (0: load in the training process)."""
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
    init_partial: bool = False
    """Load the tensors of ``init`` whose names and shapes fit the model, widen those that only
    gain input channels (zeros on the new ones), leave the rest fresh (the log lists each):
    an ablation preset warm-started from a related network."""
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
    ema_decay: float = 0.0
    """Validate and export an exponential moving average of the trained weights (parameters
    and BatchNorm statistics), ``shadow = d * shadow + (1 - d) * weights`` after every step;
    0 = off (the live weights). The horizon is about ``1 / (1 - d)`` steps (0.998: 500)."""
    frozen_batchnorm: bool = False
    """Keep the trainable modules' BatchNorm layers in eval mode while training: their running
    statistics stay those of the starting weights (``train.init``) and normalise every batch,
    their scale and shift are still trained. For fine-tuning a trained file at a small batch,
    where batch statistics of 4 samples differ from the running ones the file validated with.
    No re-estimate at validation then (``bn_recalibration_batches`` is not used)."""
    bn_recalibration_batches: int = 50
    """At each validation, also re-estimate the BatchNorm running statistics of the trainable
    modules on this many fixed training batches and keep whichever statistics (moving
    averages or re-estimated) validate better (0 = off). The moving averages lag the weights
    mid-schedule and made validation jump; at the end of a cosine schedule they are slightly
    better than the re-estimate from augmented batches (weights/HISTORY.md)."""


@dataclass
class TrainConfig:
    model: Any = MISSING
    data: TrainData = field(default_factory=TrainData)
    train: TrainOptions = field(default_factory=TrainOptions)
    progress: ProgressOptions = field(default_factory=ProgressOptions)
    """Steps, loss and ETA: a bar on a terminal, else a log line every ``interval_s`` (rank 0)."""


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


def model_choice(argv: list[str]) -> str | None:
    """The ``model=`` (or ``+model=``) choice among command-line overrides, if any."""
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
    cfg.model_name = base_model(model_choice(overrides) or "completion", names)
    return cfg


def base_model(choice: str, names: list[str]) -> str:
    """The installed model a preset builds on: a preset in ``conf/model/`` names it first in its
    ``defaults`` (``spa_joint``: ``defaults: [spa]``); a choice that is a model is that model."""
    if choice in names:
        return choice
    from omegaconf import OmegaConf

    from smapkit.mapping.config import CONF_DIR

    preset = OmegaConf.load(Path(CONF_DIR) / "model" / f"{choice}.yaml")
    base = preset.get("defaults", [None])[0]
    if base not in names:
        raise SmapkitError(f"model preset {choice} must start with `defaults: [<model>]` naming one of {names}")
    return base
