"""What the generic training app (``python -m smapkit.train``) needs from these networks: one
:class:`~smapkit.training.task.TrainingTask` per model, behind the ``smapkit.models`` entry points.

The paper's three stages:
  1. ``model=completion``: the completion network alone (L1 + edge-aware smoothness);
  2. ``model=spa model.completion_weights=<stage 1 file>``: SPA-MVSNet with the completion
     network frozen (its prior centres the volume, its features enter the decoder);
  3. ``model=spa_joint train.init=<stage 2 file>``: both fine-tuned together (completion loss
     added to the MVS loss).
``model=simplerecon`` trains the baseline MVS network (no prior) with the same budget.
The ablation presets in ``conf/model/`` change the architecture knobs of ``model=spa``;
``model=spa_fine`` (beyond the paper) trains a fine matching stage alone on top of a trained
SPA-MVSNet (:mod:`.fine_stage`).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import PluginSpec
from smapkit.training.task import TrainingTask
from smapkit_plugins.networks.checkpoint import build_module, read_weights, resolve_weights, save_weights
from smapkit_plugins.networks.completion import CompletionNet, CompletionNetConfig
from smapkit_plugins.networks.losses import completion_loss, mvs_loss
from smapkit_plugins.networks.mvs import MatchingSettings, MVSNet, MVSNetConfig, PriorSettings, settings_of

log = logging.getLogger(__name__)


@dataclass
class CompletionTaskConfig:
    """Stage 1: the depth-completion network alone."""

    w_rec: float = 1.0
    w_smooth: float = 1.0
    """The paper's equal weights of the L1 and smoothness terms."""


@dataclass
class SimpleReconTaskConfig(MatchingSettings):
    """The baseline MVS network: fronto-parallel planes, no prior."""

    w_grad: float = 1.0
    w_normals: float = 1.0
    w_multiview: float = 0.2
    freeze_coarse: bool = False
    """Train only the fine stage; the rest of the MVS network keeps ``train.init``'s weights."""
    w_coarse: float = 0.0
    """With a fine stage trained jointly: the coarse outputs' own loss (as if trained without the
    fine stage: gradient, normals and multi-view terms on the stride-2 depth) added with this weight."""


@dataclass
class SpaTaskConfig(PriorSettings, SimpleReconTaskConfig):
    """SPA-MVSNet (stage 2; stage 3 with ``finetune_completion``)."""

    volume: str = "prior"
    fuse: str = "decoder"
    prior_residual: bool = True
    completion_weights: str = ""
    """Weights file of the trained completion network (stage 1); required."""
    finetune_completion: bool = False
    """Stage 3: train the completion network too (its loss is added)."""
    w_completion: float = 1.0


class _NetworkTask(TrainingTask):
    """Export and initialisation through smapkit weights files."""

    shipped = ""
    """The file under ``weights/`` that ``"shipped"`` names."""

    @classmethod
    def starting_weights(cls, weights: str, who: str) -> Path:
        return resolve_weights(weights, cls.shipped, who)

    def export(self, path: Path, meta: dict) -> None:
        save_weights(path, self.modules(), meta)

    def initialise(self, path: Path, partial: bool = False) -> list[str]:
        """Load the modules of ``path`` this task has; a file without a fine stage initialises
        a network with one (the stage starts fresh). ``partial``: load every tensor whose name
        and shape fit and leave the others fresh (a preset warm-started from a related
        network); the names returned then say how many tensors of each module it filled."""
        blob = read_weights(path)
        loaded = []
        for name, module in self.modules().items():
            if name not in blob["modules"]:
                continue
            state = blob["modules"][name]["state_dict"]
            if partial:
                fitting, widened, fresh = partial_state(module.state_dict(), state)
                module.load_state_dict({**fitting, **widened}, strict=False)
                log.info("%s: module '%s' takes %d tensors from the file, %d widened (new input channels "
                         "zero: %s), %d fresh (%s)", path, name, len(fitting), len(widened),
                         ", ".join(sorted(widened)[:4]) or "none", len(fresh), ", ".join(fresh[:4]) or "none")
                loaded.append(f"{name} ({len(fitting)} tensors, {len(widened)} widened, {len(fresh)} fresh)")
                continue
            fresh = [k for k in module.state_dict() if k.startswith("fine.") and k not in state]
            try:
                missing, unexpected = module.load_state_dict(state, strict=False)
                if unexpected or set(missing) - set(fresh):
                    raise RuntimeError(f"missing keys {sorted(set(missing) - set(fresh))[:3]}, "
                                       f"unexpected keys {sorted(unexpected)[:3]}")
            except RuntimeError as exc:
                raise SmapkitError(f"{path}: module '{name}' does not fit this model: "
                                   f"{str(exc).strip().splitlines()[0]}; train.init_partial=true loads "
                                   "what fits") from None
            loaded.append(name)
        if not loaded:
            raise SmapkitError(f"{path} holds {', '.join(blob['modules'])}, none of this model's "
                               f"modules ({', '.join(self.modules())})")
        return loaded


class CompletionTask(_NetworkTask):
    single_view = True
    shipped = "spa.pt"          # the completion network lives in spa.pt

    def __init__(self, cfg: CompletionTaskConfig | None = None) -> None:
        self.cfg = cfg or CompletionTaskConfig()
        self.net = CompletionNet(CompletionNetConfig())

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"completion": self.net}

    def loss(self, batch) -> dict:
        out = self.net(batch["images"][:, 0], batch["sparse"])
        return completion_loss(out.depth_b1hw, batch["depth"][:, 0], batch["images"][:, 0],
                               self.cfg.w_rec, self.cfg.w_smooth)

    def predict(self, batch) -> torch.Tensor:
        return self.net(batch["images"][:, 0], batch["sparse"]).depth_b1hw


class SimpleReconTask(_NetworkTask):
    shipped = "simplerecon.pt"

    def __init__(self, cfg: SimpleReconTaskConfig | None = None) -> None:
        self.cfg = cfg or SimpleReconTaskConfig()
        self.net = MVSNet(self._net_config())
        self._freeze()

    def _net_config(self) -> MVSNetConfig:
        return MVSNetConfig(**settings_of(self.cfg, MatchingSettings))

    def _freeze(self) -> None:
        if self.cfg.freeze_coarse:
            if self.net.fine is None:
                raise SmapkitError("model.freeze_coarse=true trains only the fine stage; add model.fine_hypotheses=N")
            self.net.freeze_coarse = True

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"mvs": self.net}

    def trainable(self) -> list[torch.nn.Module]:
        return [self.net.fine] if self.cfg.freeze_coarse else [self.net]

    def set_training(self, training: bool) -> None:
        super().set_training(training)
        if self.cfg.freeze_coarse:
            self.net.fine.train(training)

    def _mvs_loss(self, depths, batch) -> dict:
        c = self.cfg
        exact = batch.get("gt_world_T_cam", batch["world_T_cam"])     # the network may see a tracker's error
        terms = mvs_loss(depths, batch["depth"][:, 0], batch["K"], batch["depth"][:, 1:], exact,
                         c.w_grad, c.w_normals, c.w_multiview)
        if c.w_coarse > 0 and self.net.fine is not None and not c.freeze_coarse:
            coarse = mvs_loss(depths[:-1], batch["depth"][:, 0], batch["K"], batch["depth"][:, 1:], exact,
                              c.w_grad, c.w_normals, c.w_multiview)
            terms["coarse"] = coarse["loss"].detach()
            terms["loss"] = terms["loss"] + c.w_coarse * coarse["loss"]
        return terms

    def loss(self, batch) -> dict:
        out = self.net(batch["images"], batch["K"], batch["world_T_cam"])
        return self._mvs_loss(out.depths, batch)

    def predict(self, batch) -> torch.Tensor:
        return self.net(batch["images"], batch["K"], batch["world_T_cam"]).depth_b1hw


class SpaTask(SimpleReconTask):
    shipped = "spa.pt"

    @classmethod
    def init_overrides(cls, init: Path) -> list[str]:
        return [f"model.completion_weights={init}"]     # the frozen completion network too

    def __init__(self, cfg: SpaTaskConfig | None = None) -> None:
        cfg = cfg or SpaTaskConfig()
        if not cfg.completion_weights:
            raise SmapkitError("model=spa needs model.completion_weights=<weights file of stage 1 "
                               "(model=completion)>")
        path = Path(cfg.completion_weights).expanduser()
        if not path.is_file():
            raise SmapkitError(f"model=spa: completion weights {path} not found")
        self.completion = build_module(path, "completion", CompletionNet, CompletionNetConfig, "model=spa")
        super().__init__(cfg)

    def _net_config(self) -> MVSNetConfig:
        return MVSNetConfig(**settings_of(self.cfg, MatchingSettings, PriorSettings),
                            prior_feature_channels=tuple(self.completion.feature_channels))

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"completion": self.completion, "mvs": self.net}

    def trainable(self) -> list[torch.nn.Module]:
        mvs = super().trainable()
        return [self.completion] + mvs if self.cfg.finetune_completion else mvs

    def _forward(self, batch):
        ref = batch["images"][:, 0]
        if self.cfg.finetune_completion and self.completion.training:
            prior = self.completion(ref, batch["sparse"])
        else:
            with torch.no_grad():
                prior = self.completion(ref, batch["sparse"])
        out = self.net(batch["images"], batch["K"], batch["world_T_cam"], prior.depth_b1hw, prior.features)
        return prior, out

    def loss(self, batch) -> dict:
        prior, out = self._forward(batch)
        losses = self._mvs_loss(out.depths, batch)
        if self.cfg.finetune_completion:
            comp = completion_loss(prior.depth_b1hw, batch["depth"][:, 0], batch["images"][:, 0])
            losses["completion"] = comp["loss"].detach()
            losses["loss"] = losses["loss"] + self.cfg.w_completion * comp["loss"]
        return losses

    def predict(self, batch) -> torch.Tensor:
        return self._forward(batch)[1].depth_b1hw


SPEC_COMPLETION = PluginSpec(name="completion", config=CompletionTaskConfig, target=CompletionTask,
                             description="stage 1: the depth-completion network alone")
SPEC_SIMPLERECON = PluginSpec(name="simplerecon", config=SimpleReconTaskConfig, target=SimpleReconTask,
                              description="the SimpleRecon-style baseline MVS network")
SPEC_SPA = PluginSpec(name="spa", config=SpaTaskConfig, target=SpaTask,
                      description="SPA-MVSNet (stage 2, completion frozen; stage 3 with finetune_completion)")


def partial_state(own: dict[str, torch.Tensor], file: dict[str, torch.Tensor]
                  ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], list[str]]:
    """What of a weights file's ``file`` state fits a module whose state is ``own``:
    ``(fitting, widened, fresh)``. Tensors of equal name and shape fit. A weight whose shape
    differs only by more input channels (dim 1: a layer that now also reads the completion
    features, which are concatenated last) is widened: the file's weights on its first
    channels, zeros on the new ones, so those layers compute what the file's did. The rest
    (names of ``own``) keep their fresh initialisation."""
    fitting, widened = {}, {}
    for key, mine in own.items():
        theirs = file.get(key)
        if theirs is None:
            continue
        if theirs.shape == mine.shape:
            fitting[key] = theirs
        elif (mine.dim() >= 2 and theirs.dim() == mine.dim() and mine.shape[0] == theirs.shape[0]
              and mine.shape[2:] == theirs.shape[2:] and mine.shape[1] > theirs.shape[1]):
            grown = torch.zeros_like(mine)
            grown[:, :theirs.shape[1]] = theirs.to(mine.dtype)
            widened[key] = grown
    fresh = sorted(set(own) - set(fitting) - set(widened))
    return fitting, widened, fresh
