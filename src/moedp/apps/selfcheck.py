"""The self-check (`moedp selfcheck`): a one-minute check that the policy core works on this machine.

It trains a small low-dim MoE-DP and DP on a synthetic two-skill problem (the observation says
which skill is active, the skill decides the action sequence), then reports the loss, the
parameter counts, the sampling latency and which expert the router picks for each skill.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from tqdm import tqdm

from moedp.policy import DiffusionConfig, DiffusionPolicy, EncoderConfig, MoEConfig, PolicyConfig, UnetConfig


def synthetic_batch(batch: int, generator):
    """Skill 0 moves +x, skill 1 moves -y; the 'object' observation carries a one-hot skill id."""
    skill = torch.randint(0, 2, (batch,), generator=generator)
    pos = torch.rand(batch, 2, 3, generator=generator) * 2 - 1
    obs = {
        "robot0_eef_pos": pos,
        "object": torch.nn.functional.one_hot(skill, 2).float()[:, None].expand(-1, 2, -1),
    }
    direction = torch.tensor([[0.5, 0.0, 0.0], [0.0, -0.5, 0.0]])[skill]
    steps = torch.linspace(0.1, 1.0, 16)[None, :, None]
    action = torch.cat([direction[:, None] * steps, -pos[:, -1:, :].expand(-1, 16, -1) * 0.2], dim=-1)
    action = torch.cat([action, torch.ones(batch, 16, 1)], dim=-1)  # 7-D: xyz, rot, gripper
    return {"obs": obs, "action": action}, skill


def selfcheck(steps: int = 300, seed: int = 0) -> int:
    """Train, sample and print the figures; 0 when everything ran."""
    torch.set_num_threads(1)  # tiny networks: threads only add synchronisation cost
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    paper_moe = DiffusionPolicy(PolicyConfig()).num_parameters()
    paper_dp = DiffusionPolicy(PolicyConfig(moe=None)).num_parameters()
    print(f"paper image config: MoE-DP {paper_moe / 1e6:.1f}M parameters, DP {paper_dp / 1e6:.1f}M")

    stats = {
        "robot0_eef_pos": {"min": -np.ones(3), "max": np.ones(3)},
        "object": {"min": np.zeros(2), "max": np.ones(2)},
        "action": {"min": -np.ones(7) * 0.7, "max": np.ones(7) * 1.0},
    }
    for name, moe in (
        ("MoE-DP", MoEConfig(num_experts=4, top_k=1, load_balance_weight=0.1, entropy_weight=0.05)),
        ("DP", None),
    ):
        config = PolicyConfig(
            encoder=EncoderConfig(cameras=(), lowdim={"robot0_eef_pos": 3, "object": 2}),
            moe=moe,
            unet=UnetConfig(down_dims=(32, 64), step_embed_dim=32),
            diffusion=DiffusionConfig(sampler="ddim", num_inference_steps=10),
        )
        policy = DiffusionPolicy(config)
        policy.fit_normalizer(stats)
        optim = torch.optim.AdamW(policy.parameters(), lr=1e-3, weight_decay=1e-6)
        start = time.perf_counter()
        bar = tqdm(range(steps), desc=f"train {name}", leave=False)
        for _ in bar:
            batch, _ = synthetic_batch(64, g)
            loss, logs = policy.compute_loss(batch)
            optim.zero_grad()
            loss.backward()
            optim.step()
            bar.set_postfix(loss=f"{logs['diffusion_loss']:.3f}")
        train_s = time.perf_counter() - start
        policy.eval()
        batch, skill = synthetic_batch(256, g)
        start = time.perf_counter()
        out = policy.predict_action(batch["obs"], generator=g)
        error = (out.action_pred - batch["action"]).abs().mean().item()
        print(
            f"{name}: {policy.num_parameters() / 1e3:.0f}k parameters, {steps} steps in {train_s:.1f}s, "
            f"last diffusion loss {logs['diffusion_loss']:.3f}, mean |action error| {error:.3f} "
            f"(DDIM-10 on 256 samples in {time.perf_counter() - start:.2f}s)"
        )
        if out.routing is not None:
            chosen = out.routing.indices[:, -1, 0]
            for s in (0, 1):
                counts = torch.bincount(chosen[skill == s], minlength=4).tolist()
                print(f"  skill {s}: samples per expert {counts}")
    print("selfcheck passed")
    return 0
