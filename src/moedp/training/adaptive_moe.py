"""Adapting the MoE layer inside one training run (`--set adaptive.*`, config.AdaptiveMoEConfig).

The paper chose experts, top-k, lambda and beta per task by hand (Table 2); `moedp sweep
--auto-moe` searches them with many short runs. This is the cheap alternative inside one run:

- start wide (e.g. 16 experts) and, every `every_steps` steps until `prune_until` of the budget,
  prune the experts that win (router argmax) fewer than `prune_share` of a uniform router's share
  of a fixed set of training windows: the router gives them probability 0 from then on
  (`MoE.prune`; the weights stay, so checkpoints keep their shape);
- steer beta, the entropy loss weight, so that the router's mean entropy, as a fraction of
  ln(active experts), moves to `target_entropy`: beta *= exp(gain * (fraction - target)), a
  multiplicative controller that raises beta while the router is flatter than the target.

The router is measured on the trained model (not the EMA copy) without gradient, on up to
PROBE_WINDOWS windows spread evenly over the training set; the measurement changes no random
stream, so a run with the controller off is bitwise the run without it. The decisions and the
current beta travel with the checkpoint (`state_dict`), so a resumed run decides the same.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from moedp.policy.variants import MOE_DP
from moedp.training.config import AdaptiveMoEConfig

PROBE_WINDOWS = 2048
PROBE_BATCH = 256
MIN_ENTROPY_WEIGHT = 1e-5


class AdaptiveMoE:
    """`after_step(step, policy)` at every training step; returns a line to print, or None."""

    def __init__(self, config: AdaptiveMoEConfig, total_steps: int, train_set, policy):
        if config.every_steps < 0:
            raise ValueError(f"adaptive.every_steps must be >= 0, got {config.every_steps}")
        if not 0.0 <= config.prune_share < 1.0:
            raise ValueError(f"adaptive.prune_share must be in [0, 1), got {config.prune_share}")
        if config.target_entropy is not None and not 0.0 < config.target_entropy < 1.0:
            raise ValueError(
                f"adaptive.target_entropy must be in (0, 1) (a fraction of ln experts), "
                f"got {config.target_entropy}"
            )
        self.config, self.total_steps = config, total_steps
        self.enabled = config.every_steps > 0 and (
            config.prune_share > 0 or config.target_entropy is not None
        )
        if self.enabled and policy.moe is None:
            raise ValueError(f"adaptive.* adapts the MoE layer; this method has none (use method {MOE_DP})")
        # never fewer than top_k + 1: MoE.prune refuses to leave only the experts every row runs
        self.min_experts = max(config.min_experts, policy.moe.top_k + 1) if policy.moe is not None else 0
        self.entropy_weight = policy.entropy_weight
        self.history: list[dict[str, Any]] = []  # one entry per measurement
        self.train_set = train_set
        picks = np.linspace(0, len(train_set) - 1, num=min(PROBE_WINDOWS, len(train_set))).round().astype(int)
        self._probe = np.unique(picks).tolist()

    def state_dict(self) -> dict[str, Any]:
        return {"entropy_weight": self.entropy_weight, "history": self.history}

    def load_state_dict(self, state: dict[str, Any], policy) -> None:
        self.entropy_weight, self.history = float(state["entropy_weight"]), list(state["history"])
        policy.entropy_weight = self.entropy_weight

    @torch.no_grad()
    def measure(self, policy) -> tuple[np.ndarray, float]:
        """(share of the probe windows' observation steps each expert wins, mean router entropy
        as a fraction of ln(active experts))."""
        was_training = policy.training
        policy.eval()  # e.g. the image encoder's centre crop: no random draw
        device, probs = next(policy.parameters()).device, []
        try:
            for start in range(0, len(self._probe), PROBE_BATCH):  # batches: image windows are large
                obs = self.train_set.__getitems__(self._probe[start : start + PROBE_BATCH])["obs"]
                _, routing = policy.condition({k: v.to(device) for k, v in obs.items()})
                probs.append(routing.probs.reshape(-1, routing.num_experts).double())
        finally:
            policy.train(was_training)
        probs = torch.cat(probs)
        wins = torch.bincount(probs.argmax(dim=-1), minlength=probs.shape[-1]).double()
        entropy = -(probs * torch.log(probs.clamp_min(1e-30))).sum(dim=-1).mean().item()
        active = len(policy.moe.active_experts)
        return (wins / wins.sum()).cpu().numpy(), entropy / math.log(active) if active > 1 else 0.0

    def after_step(self, step: int, policy) -> str | None:
        cfg = self.config
        if not self.enabled or step % cfg.every_steps:
            return None
        shares, entropy = self.measure(policy)
        active = policy.moe.active_experts
        entry: dict[str, Any] = {
            "step": step,
            "entropy": round(entropy, 4),
            "shares": [round(float(s), 4) for s in shares],
        }
        notes = []
        if cfg.prune_share > 0 and step <= cfg.prune_until * self.total_steps:
            unused = [i for i in active if shares[i] < cfg.prune_share / len(active)]
            room = len(active) - self.min_experts
            if unused and room > 0:
                prune = sorted(sorted(unused, key=lambda i: (shares[i], i))[:room])  # the least used go first
                policy.moe.prune(prune)
                entry["pruned"] = prune
                notes.append(f"pruned experts {prune} ({len(active) - len(prune)} left)")
        if cfg.target_entropy is not None:
            factor = math.exp(cfg.entropy_gain * (entropy - cfg.target_entropy))
            self.entropy_weight = min(
                max(self.entropy_weight * factor, MIN_ENTROPY_WEIGHT), cfg.max_entropy_weight
            )
            policy.entropy_weight = self.entropy_weight
        entry["entropy_weight"] = self.entropy_weight
        entry["active"] = len(policy.moe.active_experts)
        self.history.append(entry)
        if not notes:
            return None
        return (
            f"step {step}: adaptive MoE: "
            + "; ".join(notes)
            + f"; router entropy {entropy:.2f} x ln N, beta {self.entropy_weight:.4g}"
        )

    def scalars(self) -> dict[str, float]:
        """What the log line carries (the last measurement's figures)."""
        if not self.history:
            return {}
        last = self.history[-1]
        return {
            "adaptive/entropy_weight": last["entropy_weight"],
            "adaptive/active_experts": last["active"],
            "adaptive/router_entropy": last["entropy"],
        }

    def summary(self) -> dict[str, Any] | None:
        if not self.enabled:
            return None
        last = self.history[-1] if self.history else {}
        pruned = sorted(i for entry in self.history for i in entry.get("pruned", []))
        return {
            "active_experts": last.get("active"),
            "pruned": pruned,
            "entropy_weight": self.entropy_weight,
            "router_entropy": last.get("entropy"),
        }
