"""Training throughput of the `cpu_lowdim` preset (MLP denoiser) beside the reference
configuration (UNet down_dims (64, 128, 256), batch 128: the one measured at 3/20 on
PickPlaceCan), for DP and MoE-DP, in the same process. Prints steps/s and samples/s; no
thresholds asserted.

    python benchmarks/bench_cpu_recipe.py [--task table_cleanup] [--object-dim 30] [--seconds 20]
        [--threads 1]

The data is synthetic with the preset's shapes (time per step does not depend on the values).
One thread is the preset's setting: two runs side by side, one core each.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from moedp.policy import DiffusionPolicy, PolicyConfig, UnetConfig
from moedp.training.presets import make_preset


def policy_for(config: PolicyConfig, object_dim: int) -> DiffusionPolicy:
    lowdim = {k: (object_dim if d < 0 else d) for k, d in config.encoder.lowdim.items()}
    config = dataclasses.replace(config, encoder=dataclasses.replace(config.encoder, lowdim=lowdim))
    policy = DiffusionPolicy(config)
    stats = {k: {"min": -np.ones(d), "max": np.ones(d)} for k, d in lowdim.items()}
    stats["action"] = {"min": -np.ones(config.action_dim), "max": np.ones(config.action_dim)}
    policy.fit_normalizer(stats)
    return policy


def steps_per_second(policy: DiffusionPolicy, batch_size: int, lr: float, seconds: float) -> float:
    config = policy.config
    obs = {k: torch.randn(batch_size, config.n_obs_steps, d) for k, d in config.encoder.lowdim.items()}
    batch = {"obs": obs, "action": torch.rand(batch_size, config.horizon, config.action_dim) * 2 - 1}
    optim = torch.optim.AdamW(policy.parameters(), lr=lr)
    policy.train()

    def step():
        loss, _ = policy.compute_loss(batch)
        optim.zero_grad()
        loss.backward()
        optim.step()

    for _ in range(3):  # warm-up
        step()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        steps += 1
    return steps / (time.perf_counter() - start)


def _denoiser(config: PolicyConfig) -> str:
    if config.denoiser == "mlp":
        return f"MLP {config.mlp.hidden_dim} x {config.mlp.num_blocks}"
    return f"UNet {tuple(config.unet.down_dims)}"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--task", default="table_cleanup", help="task whose MoE settings (paper Table 2) are used"
    )
    parser.add_argument("--object-dim", type=int, default=30, help="size of the low-dim `object` vector")
    parser.add_argument("--seconds", type=float, default=20.0, help="timing window per configuration")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} thread(s), {args.seconds:.0f} s per configuration, "
        f"object dim {args.object_dim}"
    )
    rows = []
    for method in ("dp", "moe_dp"):
        preset = make_preset("cpu_lowdim", args.task, method)
        reference = dataclasses.replace(
            preset.policy, denoiser="unet", unet=UnetConfig(down_dims=(64, 128, 256))
        )
        for label, config, batch in (
            ("cpu_lowdim", preset.policy, preset.optim.batch_size),
            ("reference (64,128,256)/128", reference, 128),
        ):
            torch.manual_seed(0)
            policy = policy_for(config, args.object_dim)
            rate = steps_per_second(policy, batch, preset.optim.lr, args.seconds)
            rows.append((method, label, batch, policy.num_parameters(), rate))
            print(
                f"{method:7s} {label:27s} {_denoiser(config):22s} batch {batch:4d} "
                f"params {policy.num_parameters() / 1e6:6.2f}M | {rate:6.2f} steps/s | "
                f"{rate * batch:7.0f} samples/s",
                flush=True,
            )
    for method in ("dp", "moe_dp"):
        ours, ref = (r[4] for r in rows if r[0] == method)
        print(f"{method:7s} cpu_lowdim / reference: {ours / ref:.2f}x steps/s")


if __name__ == "__main__":
    main()
