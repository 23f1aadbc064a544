"""Policy speed and size: DP vs MoE-DP at the paper's image configuration and a small CPU
low-dim one. Prints parameter counts, train-step time, predict_action latency (batch 1,
DDPM-100 and DDIM-10) and the MoE-DP / DP ratios. Figures only, no thresholds asserted.

    python benchmarks/bench_policy.py [--threads N] [--repeats R] [--skip-paper]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from moedp.policy import DiffusionPolicy, EncoderConfig, MoEConfig, PolicyConfig, UnetConfig

CPU_LOWDIM = dict(  # the cpu_lowdim preset's shapes (table_cleanup's 30-dim object vector)
    encoder=EncoderConfig(
        cameras=(), lowdim={"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 30}
    ),
    unet=UnetConfig(down_dims=(32, 64, 128)),
)
CONFIGS = {
    "paper_image": dict(batch=16, overrides={}),
    "cpu_lowdim": dict(batch=64, overrides=CPU_LOWDIM),
}


def make(name: str, moe: bool) -> DiffusionPolicy:
    overrides = CONFIGS[name]["overrides"]
    config = PolicyConfig(moe=MoEConfig() if moe else None, **overrides)
    policy = DiffusionPolicy(config)
    stats = {k: {"min": -np.ones(d), "max": np.ones(d)} for k, d in config.encoder.lowdim.items()}
    stats["action"] = {"min": -np.ones(7), "max": np.ones(7)}
    policy.fit_normalizer(stats)
    return policy


def batch_for(config: PolicyConfig, batch: int) -> dict:
    obs = {k: torch.randn(batch, config.n_obs_steps, d) for k, d in config.encoder.lowdim.items()}
    for cam in config.encoder.cameras:
        obs[cam] = torch.randint(0, 256, (batch, config.n_obs_steps, 84, 84, 3), dtype=torch.uint8)
    return {"obs": obs, "action": torch.rand(batch, config.horizon, 7) * 2 - 1}


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-paper", action="store_true", help="only the small CPU config")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), median of {args.repeats}")
    names = [n for n in CONFIGS if not (args.skip_paper and n == "paper_image")]
    for name in names:
        results = {}
        for label, moe in (("DP", False), ("MoE-DP", True)):
            torch.manual_seed(0)
            policy = make(name, moe)
            data = batch_for(policy.config, CONFIGS[name]["batch"])
            optim = torch.optim.AdamW(policy.parameters(), lr=1e-4)

            def train_step():
                loss, _ = policy.compute_loss(data)
                optim.zero_grad()
                loss.backward()
                optim.step()

            policy.train()
            train = timed(train_step, args.repeats)
            policy.eval()
            one = {k: v[:1] for k, v in data["obs"].items()}
            ddpm = timed(
                lambda: policy.predict_action(one, sampler="ddpm", num_inference_steps=100), args.repeats
            )
            ddim = timed(
                lambda: policy.predict_action(one, sampler="ddim", num_inference_steps=10), args.repeats
            )
            results[label] = (policy.num_parameters(), train, ddpm, ddim)
            print(
                f"{name:12s} {label:7s} params {results[label][0] / 1e6:8.2f}M | train step (batch "
                f"{CONFIGS[name]['batch']}) {train * 1e3:8.1f} ms | predict DDPM-100 {ddpm * 1e3:8.1f} ms | "
                f"DDIM-10 {ddim * 1e3:7.1f} ms"
            )
        dp, moe = results["DP"], results["MoE-DP"]
        print(
            f"{name:12s} MoE-DP/DP: params {moe[0] / dp[0]:.3f}, train {moe[1] / dp[1]:.3f}, "
            f"DDPM-100 {moe[2] / dp[2]:.3f}, DDIM-10 {moe[3] / dp[3]:.3f}"
        )


if __name__ == "__main__":
    main()
