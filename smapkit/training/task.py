"""The contract between a trainable network and the training app (``python -m smapkit.train``).

A plugin's ``smapkit.models`` entry point names a :class:`~smapkit.core.interfaces.PluginSpec`
whose target builds a :class:`TrainingTask` from the model's config; the app supplies data,
optimisation, checkpoints, validation and multi-process training
(:mod:`smapkit.training.loop`).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import torch

from smapkit.core.errors import SmapkitError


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
    def initialise(self, path: Path, partial: bool = False) -> list[str]:
        """Load the modules a weights file holds (by name); returns the names loaded.
        ``partial`` (``train.init_partial``): load the tensors that fit, leave the rest fresh."""

    def set_training(self, training: bool) -> None:
        trainable = {id(m) for m in self.trainable()}
        for module in self.modules().values():
            module.train(training and id(module) in trainable)

    # Class methods: asked before the task is built (``python -m smapkit.training.device``).
    @classmethod
    def starting_weights(cls, weights: str, who: str) -> Path:
        """The weights file a run of this model starts from (``train.init``): ``weights`` is a
        path, or ``"shipped"`` for the file the plugin ships. Default: a path only (a model
        without shipped weights); ``who`` names the setting in the error."""
        path = Path(weights).expanduser()
        if weights == "shipped" or not path.is_file():
            raise SmapkitError(f"{who}: " + (f"{cls.__name__} ships no weights; give a weights file"
                                            if weights == "shipped" else f"weights file {path} not found"))
        return path

    @classmethod
    def init_overrides(cls, init: Path) -> list[str]:
        """More ``python -m smapkit.train`` overrides for a run that starts from the weights file
        ``init`` (``model=spa``: its frozen completion network comes from the same file)."""
        return []


def task_class(name: str) -> type[TrainingTask]:
    """What model ``name``'s entry point builds, not built (for the class methods above); a
    target that is not a TrainingTask class gets the defaults."""
    from smapkit.core.registry import resolve_target, default_registry

    target = resolve_target(default_registry().get("model", name).target)
    return target if isinstance(target, type) and issubclass(target, TrainingTask) else TrainingTask
