"""Training presets: `paper_image` (the paper's setting, a GPU job) and CPU-sized ones.

A preset is a function of (task, method) returning a TrainConfig; `--set` overrides follow.
The MoE settings per task are the paper's Table 2.
"""

from __future__ import annotations

from typing import Any

from moedp.errors import ConfigError
from moedp.policy.config import (
    DiffusionConfig,
    EncoderConfig,
    MlpDenoiserConfig,
    MoEConfig,
    PolicyConfig,
    UnetConfig,
)
from moedp.policy.variants import get_variant
from moedp.training.config import INFER_FROM_DATA, DataConfig, EvalConfig, OptimConfig, TrainConfig

# task -> (experts, top-k, lambda (load balance), beta (entropy)); paper Table 2
PAPER_MOE: dict[str, tuple[int, int, float, float]] = {
    "hammer_cleanup": (8, 2, 0.1, 0.01),
    "kitchen": (16, 2, 0.1, 0.007),
    "coffee_preparation": (16, 4, 0.1, 0.01),
    "mug_cleanup": (16, 4, 0.1, 0.01),
    "kitchen_cleanup": (16, 2, 0.1, 0.01),
    "table_cleanup": (16, 2, 0.1, 0.01),
    "pick_two_cubes": (16, 2, 0.1, 0.03),
    "duck_place_drawer_close": (16, 2, 0.1, 0.04),
    "duck_place_bowl_transport": (16, 2, 0.1, 0.03),
}
DEFAULT_MOE = (16, 2, 0.1, 0.01)  # a user's own dataset or a task not in the table

PROPRIO = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2}


def moe_for(task: str | None) -> MoEConfig:
    experts, top_k, lam, beta = PAPER_MOE.get(task or "", DEFAULT_MOE)
    return MoEConfig(num_experts=experts, top_k=top_k, load_balance_weight=lam, entropy_weight=beta)


def bottleneck_for(task: str | None, method: str, activation: str = "mish") -> dict[str, Any]:
    """PolicyConfig's fields for what sits between encoder and denoiser: the method's own
    (moedp.policy.variants), made from the task's MoE settings with `activation`; the others None."""
    moe = moe_for(task)
    moe.activation = activation
    return get_variant(method).policy_fields(moe)


def paper_image(task: str | None, method: str) -> TrainConfig:
    """Both 84x84 cameras + proprioception, ResNet18, DP's UNet (512, 1024, 2048), batch 128,
    500 epochs, 50 rollouts every 10 epochs, DDPM-100 at evaluation (DP's settings)."""
    policy = PolicyConfig(encoder=EncoderConfig(lowdim=dict(PROPRIO)), **bottleneck_for(task, method))
    return TrainConfig(
        task=task,
        method=method,
        preset="paper_image",
        policy=policy,
        optim=OptimConfig(),
        eval=EvalConfig(sampler="ddpm"),
    )


# A step budget, not epochs: the same training time whatever the demos' length. The denoiser
# is a residual MLP (a deviation from DP's UNet) with SiLU instead of Mish (4.5x cheaper on the
# CPU): on 2 cores it sees far more samples per second than UNet (32, 64, 128) and reached higher
# success in the same time (docs/cpu_recipe.md). bf16 where the CPU computes it: a step costs about
# half the float32 one, so 56k bf16 steps take the wall time of the 28k float32 steps of
# results/cpu_lowdim, and raised nominal success for DP on both tasks and MoE-DP on Kitchen Cleanup
# (docs/cpu_recipe.md, "The same wall time in bf16"). On a CPU without bf16 (precision auto falls
# back to float32) the same 56k steps take twice as long. One thread per run, always: a second
# thread is 7-50x slower whenever the other core is busy (measured); two runs side by side use
# both cores.
CPU_LOWDIM_STEPS = 56_000


def cpu_lowdim(task: str | None, method: str) -> TrainConfig:
    """State-only policy sized for 2 cores: proprioception + object state (with object-minus-
    gripper offsets), MLP denoiser 256 x 3 residual blocks, SiLU (denoiser and MoE experts),
    batch 256, lr 1e-3 with 200 warm-up steps and a cosine decay over 56k steps, bf16 where the
    hardware computes it (precision auto), DDIM-10. The float32 28k-step recipe of
    results/cpu_lowdim: `--set precision=fp32 --set optim.max_steps=28000`.
    `--set policy.denoiser=unet` with `policy.unet.down_dims=[32,64,128]` and
    `optim.batch_size=64` gives the UNet recipe."""
    encoder = EncoderConfig(cameras=(), lowdim={**PROPRIO, "object": INFER_FROM_DATA})
    policy = PolicyConfig(
        encoder=encoder,
        **bottleneck_for(task, method, activation="silu"),
        denoiser="mlp",
        mlp=MlpDenoiserConfig(hidden_dim=256, num_blocks=3, activation="silu"),
        unet=UnetConfig(down_dims=(32, 64, 128)),
        diffusion=DiffusionConfig(sampler="ddim", num_inference_steps=10),
    )
    return TrainConfig(
        task=task,
        method=method,
        preset="cpu_lowdim",
        policy=policy,
        threads=1,
        precision="auto",
        optim=OptimConfig(
            lr=1e-3, warmup_steps=200, batch_size=256, num_epochs=1000, max_steps=CPU_LOWDIM_STEPS
        ),
        # no evaluation during training: 100 rollouts cost as much CPU as the
        # training itself; `moedp eval` (or scripts/experiments.py) evaluates after
        eval=EvalConfig(every_epochs=0, sampler="ddim", num_inference_steps=10),
    )


# The image runs of docs/cpu_recipe.md ("The image policy on the CPU"): 20k steps at batch 32, bf16
# where the CPU has it, took 50-115 minutes of a shared core each; one evaluation after training.
CPU_IMAGE_STEPS = 20_000


def cpu_image(task: str | None, method: str) -> TrainConfig:
    """Both cameras at a quarter-width ResNet18-GN and the UNet (64, 128, 256), batch 32, lr 3e-4
    with 200 warm-up steps and a cosine over 20k steps, bf16 where the hardware computes it
    (precision auto), DDIM-10: the recipe of the image runs in results/image (docs/cpu_recipe.md;
    image training at paper scale is a GPU job)."""
    encoder = EncoderConfig(lowdim=dict(PROPRIO), backbone_width=0.25)
    policy = PolicyConfig(
        encoder=encoder,
        **bottleneck_for(task, method),
        unet=UnetConfig(down_dims=(64, 128, 256)),
        diffusion=DiffusionConfig(sampler="ddim", num_inference_steps=10),
    )
    return TrainConfig(
        task=task,
        method=method,
        preset="cpu_image",
        policy=policy,
        threads=1,
        precision="auto",
        data=DataConfig(num_workers=0),
        optim=OptimConfig(
            lr=3e-4, warmup_steps=200, batch_size=32, num_epochs=1000, max_steps=CPU_IMAGE_STEPS
        ),
        # as cpu_lowdim: 100 rollouts with both cameras cost half an hour of a core; evaluate after
        eval=EvalConfig(every_epochs=0, episodes=20, sampler="ddim", num_inference_steps=10),
    )


PRESETS = {"paper_image": paper_image, "cpu_lowdim": cpu_lowdim, "cpu_image": cpu_image}


def make_preset(name: str, task: str | None, method: str) -> TrainConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    return PRESETS[name](task, method)
