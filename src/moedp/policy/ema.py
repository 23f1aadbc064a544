"""Exponential moving average of weights with Diffusion Policy's warm-up schedule."""

from __future__ import annotations

import copy

import torch
from torch import nn


class EMA:
    """Keeps `self.model`, a frozen copy whose weights trail the trained model's.

    decay(step) = 1 - (1 + step / inv_gamma) ** -power, clipped to [min_decay, max_decay]:
    early steps follow the model closely, later ones average over ~1/(1-max_decay) steps.
    """

    def __init__(
        self,
        model: nn.Module,
        power: float = 0.75,
        inv_gamma: float = 1.0,
        min_decay: float = 0.0,
        max_decay: float = 0.9999,
    ):
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.inv_gamma = power, inv_gamma
        self.min_decay, self.max_decay = min_decay, max_decay
        self.step = 0

    def decay(self, step: int) -> float:
        value = 1.0 - (1.0 + step / self.inv_gamma) ** -self.power
        return max(self.min_decay, min(value, self.max_decay))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        decay = self.decay(self.step)
        averaged, trained, copied, sources = self._pairs(model)
        if averaged:  # one fused call: a per-tensor loop costs ~1.5 ms a step for MoE-DP's ~100 tensors
            torch._foreach_lerp_(averaged, trained, 1.0 - decay)
        if copied:  # frozen parameters and buffers (normaliser statistics etc.) are copied, not averaged
            torch._foreach_copy_(copied, sources)
        self.step += 1

    def _pairs(self, model: nn.Module) -> tuple[list[torch.Tensor], ...]:
        """(EMA tensors to average, the model's, EMA tensors to copy, the model's), rebuilt only
        when a tensor's storage changes."""
        params, buffers = list(model.parameters()), list(model.buffers())
        key = (
            tuple(t.data_ptr() for t in (*params, *buffers, *self.model.parameters(), *self.model.buffers())),
            tuple(p.requires_grad for p in params),
        )  # storage, not identity: `.to()` swaps a tensor's data
        if getattr(self, "_pairs_key", None) != key:
            averaged, trained, copied, sources = [], [], [], []
            for ema_p, p in zip(self.model.parameters(), params):
                (averaged if p.requires_grad else copied).append(ema_p)
                (trained if p.requires_grad else sources).append(p.detach())
            for ema_b, b in zip(self.model.buffers(), buffers):
                copied.append(ema_b)
                sources.append(b)
            self._pairs_key, self._pairs_lists = key, (averaged, trained, copied, sources)
        return self._pairs_lists

    def state_dict(self) -> dict:
        return {"step": self.step, "model": self.model.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.step = int(state["step"])
        self.model.load_state_dict(state["model"])
