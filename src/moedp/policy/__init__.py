"""The policy: observation encoder -> (MoE) -> conditional 1-D UNet denoiser.

This package imports neither the simulator nor the trainer, so the same policy runs on a
real robot. Start reading at `diffusion_policy.py`; the MoE layer is in `moe.py`.

Names are loaded on first use: `moedp.policy.config` (plain dataclasses) is imported by the
CLI's argument parsers without pulling in torch and diffusers.
"""

from moedp.lazy_exports import lazy_exports

_MODULE_OF = {
    "CheckpointError": "checkpoint",
    **dict.fromkeys(
        [
            "DenseMlpConfig",
            "DiffusionConfig",
            "EncoderConfig",
            "MlpDenoiserConfig",
            "MoEConfig",
            "ObservationField",
            "PolicyConfig",
            "UnetConfig",
        ],
        "config",
    ),
    "DiffusionPolicy": "diffusion_policy",
    "PolicyOutput": "diffusion_policy",
    "EMA": "ema",
    **dict.fromkeys(["MAX_ABS_VALUE", "NonFiniteError", "check_finite"], "finite"),
    **dict.fromkeys(["MoE", "RouterOverride", "RoutingInfo", "entropy_loss", "load_balance_loss"], "moe"),
}

__all__ = sorted(_MODULE_OF)


__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF, globals())
