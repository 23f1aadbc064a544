"""The `cpu_image` MoE-DP training step with its denoiser and precision changed, and the UNet's
1-D convolution on its own: the levers of docs/cpu_recipe.md ("The MLP denoiser on images, and the
other levers left on the image step").

    python benchmarks/image_step_levers.py [--rounds 3] [--seconds 4]

Steps: batch 32 of synthetic frames and proprioception, forward + backward + fused AdamW + EMA, one
thread, CPU time a step, the variants timed in alternating rounds (only ratios within one run
compare on a shared machine). Variants: the preset (everything bf16); the UNet in float32 with the
encoder in bf16; the MLP denoiser 256 x 3 and 512 x 3 (SiLU) in the UNet's place. Then the UNet's
Conv1d shapes, forward + backward: torch's convolution against one matrix product of the unfolded
input, in bf16 (autocast) and float32.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_speed import TrainStep  # noqa: E402

from moedp.policy.config import MlpDenoiserConfig  # noqa: E402


def training_step(denoiser: str = "unet", hidden: int = 256, unet_fp32: bool = False):
    """(one training step as a callable, the policy's parameter count)."""

    def edit(config):
        if denoiser == "unet":
            return config
        mlp = MlpDenoiserConfig(hidden_dim=hidden, num_blocks=3, activation="silu")
        return dataclasses.replace(config, denoiser="mlp", mlp=mlp)

    where = argparse.Namespace(task="pick_two_cubes", object_dim=0)
    step = TrainStep(torch, "moe_dp", where, "cpu_image", "bf16", edit=edit)
    if unet_fp32:
        forward = step.policy.denoiser.forward

        def float32_denoiser(x, t, cond):
            with torch.autocast("cpu", enabled=False):
                return forward(x.float(), t, cond.float())

        step.policy.denoiser.forward = float32_denoiser
    return step, sum(p.numel() for p in step.policy.parameters())


def cpu_ms(fn, seconds: float) -> float:
    start, n = time.process_time(), 0
    while time.process_time() - start < seconds:
        fn()
        n += 1
    return (time.process_time() - start) / n * 1e3


def conv1d_native(x, w, b):
    return F.conv1d(x, w, b, padding=w.shape[-1] // 2)


def conv1d_as_matmul(x, w, b):
    k, length = w.shape[-1], x.shape[-1]
    padded = F.pad(x, (k // 2, k // 2))
    columns = torch.stack([padded[..., i : i + length] for i in range(k)], dim=2).flatten(1, 2)
    return torch.matmul(w.flatten(1), columns) + b[:, None]


def conv1d_ms(fn, shape, bf16: bool, seconds: float) -> float:
    batch, c_in, c_out, length = shape
    x = torch.randn(batch, c_in, length, requires_grad=True)
    w = torch.randn(c_out, c_in, 5, requires_grad=True)
    b = torch.randn(c_out, requires_grad=True)

    def once():
        with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
            y = fn(x, w, b)
        y.float().sum().backward()

    for _ in range(5):
        once()
    return cpu_ms(once, seconds)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=4.0, help="timing window per variant and round")
    args = parser.parse_args()
    torch.set_num_threads(1)
    variants = {
        "preset: UNet (64, 128, 256), all bf16": training_step(),
        "UNet in float32, encoder in bf16": training_step(unet_fp32=True),
        "MLP denoiser 256 x 3, SiLU": training_step("mlp", 256),
        "MLP denoiser 512 x 3, SiLU": training_step("mlp", 512),
    }
    times: dict[str, list[float]] = {label: [] for label in variants}
    for _ in range(args.rounds):
        for label, (step, _) in variants.items():
            times[label].append(cpu_ms(step, args.seconds))
    print(f"cpu_image MoE-DP training step, batch 32, one thread, CPU ms, {args.rounds} alternating rounds")
    for label, (_, parameters) in variants.items():
        median, rounds = statistics.median(times[label]), ", ".join(f"{t:.1f}" for t in times[label])
        print(f"  {label:40s} {parameters / 1e6:5.2f} M parameters  median {median:6.1f}  ({rounds})")
    print("UNet Conv1d shapes (batch, in, out, length), kernel 5, forward + backward, CPU ms a call")
    for shape in [
        (32, 256, 256, 4),
        (32, 512, 128, 4),
        (32, 128, 128, 8),
        (32, 256, 256, 8),
        (32, 64, 64, 16),
    ]:
        row = {
            f"{name} {'bf16' if bf16 else 'fp32'}": conv1d_ms(fn, shape, bf16, args.seconds / 4)
            for bf16 in (True, False)
            for name, fn in (("conv", conv1d_native), ("matmul", conv1d_as_matmul))
        }
        print(f"  {shape}: " + ", ".join(f"{k} {v:.2f}" for k, v in row.items()))


if __name__ == "__main__":
    main()
