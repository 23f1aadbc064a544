"""Min-max normalisation to [-1, 1], fitted from dataset statistics and stored as buffers.

Living inside the policy means a checkpoint carries its own statistics: the policy takes raw
observations and returns raw actions, on a real robot as in simulation.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

RANGE_EPS = 1e-4  # a dimension that barely varies (e.g. a fixed fixture) maps to 0 instead of blowing up


class Normalizer(nn.Module):
    """Per-key affine maps x -> x * scale + offset with outputs in [-1, 1] over the data range."""

    def __init__(self, dims: dict[str, int]):
        super().__init__()
        self.keys = tuple(dims)
        for key, dim in dims.items():
            self.register_buffer(_name(key, "scale"), torch.ones(dim))
            self.register_buffer(_name(key, "offset"), torch.zeros(dim))
            self.register_buffer(_name(key, "min"), -torch.ones(dim))
            self.register_buffer(_name(key, "max"), torch.ones(dim))

    def fit(self, stats: dict[str, dict[str, np.ndarray | torch.Tensor]]) -> None:
        """Set the maps from {key: {"min": array, "max": array}}; every key must be present."""
        missing = [k for k in self.keys if k not in stats]
        if missing:
            raise KeyError(f"normaliser statistics missing for key(s): {', '.join(missing)}")
        for key in self.keys:
            lo = torch.as_tensor(np.asarray(stats[key]["min"]), dtype=torch.float32).flatten()
            hi = torch.as_tensor(np.asarray(stats[key]["max"]), dtype=torch.float32).flatten()
            expected = getattr(self, _name(key, "min")).shape
            if lo.shape != expected or hi.shape != expected:
                raise ValueError(
                    f"normaliser statistics for {key!r}: expected "
                    f"shape {tuple(expected)}, got {tuple(lo.shape)}"
                )
            span = hi - lo
            flat = span < RANGE_EPS
            scale = torch.where(flat, torch.ones_like(span), 2.0 / span.clamp_min(RANGE_EPS))
            offset = torch.where(flat, -lo, -1.0 - scale * lo)
            getattr(self, _name(key, "scale")).copy_(scale)
            getattr(self, _name(key, "offset")).copy_(offset)
            getattr(self, _name(key, "min")).copy_(lo)
            getattr(self, _name(key, "max")).copy_(hi)

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return x * getattr(self, _name(key, "scale")) + getattr(self, _name(key, "offset"))

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return (x - getattr(self, _name(key, "offset"))) / getattr(self, _name(key, "scale"))


def normalize_image(x: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """uint8 (or float 0..255) images -> float in [-1, 1]; `out` (float, may be `x` itself) receives them."""
    if out is None:
        return x.float() * (2.0 / 255.0) - 1.0
    return torch.mul(x, 2.0 / 255.0, out=out).sub_(1.0)


def _name(key: str, what: str) -> str:
    # buffer names may not contain dots; observation keys never contain "__"
    return f"{key.replace('.', '__')}__{what}"
