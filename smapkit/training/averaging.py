"""An exponential moving average of the trained weights (``train.ema_decay``).

With a small learning rate the held-out score of the live weights jumps from one validation
to the next by as much as a whole run gains (weights/HISTORY.md, the campaigns of 2026-12-22);
the average of the recent weights is the usual remedy (Polyak averaging). The average covers
every floating tensor of the trainable modules' state (parameters and BatchNorm statistics);
integer buffers (BatchNorm's batch counter) follow the live ones.
"""
from __future__ import annotations

import copy
from contextlib import contextmanager

import torch


class WeightAverage:
    """``shadow = decay * shadow + (1 - decay) * live`` after every :meth:`update`.

    Args:
        modules: the trainable modules, in a fixed order.
        decay: in [0, 1); the average's horizon is about ``1 / (1 - decay)`` steps.
    """

    def __init__(self, modules: list[torch.nn.Module], decay: float) -> None:
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"train.ema_decay={decay}: choose a value in [0, 1) (0 = off)")
        self.modules = list(modules)
        self.decay = float(decay)
        self.shadow = [{k: v.detach().clone() for k, v in m.state_dict().items()} for m in self.modules]

    @torch.no_grad()
    def update(self) -> None:
        for module, shadow in zip(self.modules, self.shadow):
            for k, v in module.state_dict().items():
                if v.is_floating_point():
                    shadow[k].mul_(self.decay).add_(v.detach(), alpha=1.0 - self.decay)
                else:
                    shadow[k].copy_(v)

    @contextmanager
    def applied(self):
        """Inside, the modules hold the average; what changes it there (BatchNorm statistics
        re-estimated for validation) is kept in the average; afterwards the live weights return."""
        live = [copy.deepcopy(m.state_dict()) for m in self.modules]
        for module, shadow in zip(self.modules, self.shadow):
            module.load_state_dict(shadow)
        try:
            yield
        finally:
            self.shadow = [{k: v.detach().clone() for k, v in m.state_dict().items()} for m in self.modules]
            for module, state in zip(self.modules, live):
                module.load_state_dict(state)

    def state_dict(self) -> list[dict]:
        return self.shadow

    def load_state_dict(self, shadow: list[dict]) -> None:
        self.shadow = [{k: v.clone() for k, v in s.items()} for s in shadow]
