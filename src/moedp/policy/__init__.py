"""The policy: observation encoder -> (MoE) -> conditional 1-D UNet denoiser.

This package imports neither the simulator nor the trainer, so the same policy runs on a
real robot. Start reading at `diffusion_policy.py`; the MoE layer is in `moe.py`.
"""

from moedp.policy.checkpoint import CheckpointError
from moedp.policy.config import DenseMlpConfig, DiffusionConfig, EncoderConfig, MlpDenoiserConfig, MoEConfig, PolicyConfig, UnetConfig
from moedp.policy.diffusion_policy import DiffusionPolicy, PolicyOutput
from moedp.policy.ema import EMA
from moedp.policy.moe import MoE, RouterOverride, RoutingInfo, entropy_loss, load_balance_loss

__all__ = [
    "CheckpointError", "DenseMlpConfig", "DiffusionConfig", "DiffusionPolicy", "EMA", "EncoderConfig", "MoE", "MoEConfig",
    "MlpDenoiserConfig", "PolicyConfig", "PolicyOutput", "RouterOverride", "RoutingInfo", "UnetConfig", "entropy_loss",
    "load_balance_loss",
]
