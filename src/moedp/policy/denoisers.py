"""The denoisers a policy can use, chosen by `PolicyConfig.denoiser`.

A new denoiser is one module plus one line in DENOISERS: the module defines
`build(config: PolicyConfig, cond_dim: int) -> nn.Module`, a network mapping (noisy actions
(B, H, Da), diffusion steps (B,), condition (B, cond_dim)) to the predicted noise (B, H, Da).
Modules are imported only when a policy is built, so PolicyConfig checks names without torch.
"""

from __future__ import annotations

import importlib

# name -> module defining build(config, cond_dim)
DENOISERS: dict[str, str] = {
    "unet": "moedp.policy.unet",  # Diffusion Policy's ConditionalUnet1D
    "mlp": "moedp.policy.mlp_denoiser",  # a FiLM residual MLP (CPU-scale low-dim training)
}


def build_denoiser(config, cond_dim: int):
    if config.denoiser not in DENOISERS:
        raise ValueError(f"denoiser must be one of {', '.join(DENOISERS)}, got {config.denoiser!r}")
    return importlib.import_module(DENOISERS[config.denoiser]).build(config, cond_dim)
