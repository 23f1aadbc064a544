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

    def __init__(self, model: nn.Module, power: float = 0.75, inv_gamma: float = 1.0,
                 min_decay: float = 0.0, max_decay: float = 0.9999):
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
        pairs = list(zip(self.model.parameters(), model.parameters()))
        trained = [(e, p) for e, p in pairs if p.requires_grad]
        if trained:  # one fused call: a per-tensor loop costs ~1.5 ms a step for MoE-DP's ~200 tensors
            torch._foreach_lerp_([e for e, _ in trained], [p.detach() for _, p in trained], 1.0 - decay)
        for ema_p, p in pairs:
            if not p.requires_grad:
                ema_p.copy_(p)
        for ema_b, b in zip(self.model.buffers(), model.buffers()):
            ema_b.copy_(b)  # normaliser statistics etc. are copied, not averaged
        self.step += 1

    def state_dict(self) -> dict:
        return {"step": self.step, "model": self.model.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.step = int(state["step"])
        self.model.load_state_dict(state["model"])
