"""Activation choice for the MLP denoiser and the MoE experts.

Mish is Diffusion Policy's activation; on the CPU its forward + backward costs ~4.5x SiLU's
(1.9 vs 0.4 ms on a 256 x 256 tensor, one thread), about a quarter of a small MLP's step.
"""

from __future__ import annotations

from torch import nn

ACTIVATIONS = {"mish": nn.Mish, "silu": nn.SiLU}


def make_activation(name: str, option: str = "activation") -> nn.Module:
    try:
        return ACTIVATIONS[name]()
    except KeyError:
        raise ValueError(f"{option} must be one of {sorted(ACTIVATIONS)}, got {name!r}") from None
