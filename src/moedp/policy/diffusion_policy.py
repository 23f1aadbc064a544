"""DiffusionPolicy: Diffusion Policy (Chi et al.) with an optional MoE layer (MoE-DP).

Data flow of one prediction, top to bottom:

    obs (B, To, ...) --ObsEncoder--> z (B, To, d) --MoE--> z' (B, To, d) --flatten--> cond (B, To*d)
    noise (B, H, Da) --ConditionalUnet1D(., k, cond), K denoising steps--> actions (B, H, Da)
    execute actions[:, To-1 : To-1+Ta]

With `config.moe = None` the MoE is skipped (z' = z): that is the DP baseline, the same class
and the same code path otherwise. With `config.dense` set instead, z' = MLP(z), one dense MLP
of the MoE's active width (the dp_mlp baseline: DP plus the MoE's extra compute, no routing).
Training loss: L = L_diff + lambda L_load + beta L_entropy.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn
from torch.utils._pytree import tree_flatten, tree_unflatten

from moedp import hub
from moedp.policy.checkpoint import CheckpointError, check_state_dict, load_checkpoint, save_checkpoint
from moedp.policy.config import PolicyConfig
from moedp.policy.denoisers import build_denoiser
from moedp.policy.encoder import ObsEncoder
from moedp.policy.finite import check_finite
from moedp.policy.migration import default_pruned, stack_per_expert_keys
from moedp.policy.moe import (
    DenseMlp,
    MoE,
    RouterOverride,
    RoutingInfo,
    entropy_loss,
    expert_usage,
    load_balance_loss,
)
from moedp.policy.normalizer import Normalizer
from moedp.policy.precision import autocast, check_precision
from moedp.policy.sampling import ddim_coefficients, recordings

DEFAULT_DDIM_STEPS = 10


@dataclass
class PolicyOutput:
    action: torch.Tensor  # (B, Ta, Da) the actions to execute now, unnormalised
    action_pred: torch.Tensor  # (B, H, Da) the whole predicted sequence
    routing: RoutingInfo | None  # per observation step (B, To, ...); None for DP


class DiffusionPolicy(nn.Module):
    fast_sampling = True  # predict_action's fast path; an instance may switch it off (the reference loop)
    # the networks' arithmetic (policy/precision.py), a run-time choice: not part of the config or weights
    precision = "fp32"

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        self.normalizer = Normalizer({**config.encoder.lowdim, "action": config.action_dim})
        self.encoder = ObsEncoder(config.encoder)
        d = self.encoder.feature_dim
        self.moe = MoE(d, config.moe) if config.moe is not None else None
        # beta of the training loss; training/adaptive_moe.py may steer it during a run
        self.entropy_weight = config.moe.entropy_weight if config.moe is not None else 0.0
        self.dense = DenseMlp(d, config.dense) if config.dense is not None else None
        cond_dim = config.n_obs_steps * d
        self.denoiser = build_denoiser(config, cond_dim)
        schedule = dict(
            num_train_timesteps=config.diffusion.num_train_timesteps,
            beta_schedule=config.diffusion.beta_schedule,
            clip_sample=config.diffusion.clip_sample,
            prediction_type="epsilon",
        )
        self.train_scheduler = DDPMScheduler(**schedule)
        self.samplers = {
            "ddpm": DDPMScheduler(**schedule),
            "ddim": DDIMScheduler(**schedule, set_alpha_to_one=True),
        }
        self._ddim_tables: dict[int, list[tuple[torch.Tensor, ...]]] = {}  # steps -> ddim_coefficients

    # -- set-up ---------------------------------------------------------------------------------
    def fit_normalizer(self, stats: dict[str, dict[str, np.ndarray]]) -> None:
        """stats: {key: {"min", "max"}} for every low-dim key and "action"."""
        self.normalizer.fit(stats)

    def set_precision(self, precision: str) -> "DiffusionPolicy":
        """fp32 or bf16 (resolve `auto` first: policy.precision.resolve_precision)."""
        if check_precision(precision) == "auto":
            raise ValueError("set_precision takes fp32 or bf16; resolve auto with resolve_precision")
        self.precision = precision
        return self

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def num_active_parameters(self) -> int:
        """Parameters one observation step runs through: all but the N - k experts the router
        leaves out (MoE-DP); all of them for DP and the dense baselines."""
        if self.moe is None:
            return self.num_parameters()
        per_expert = self.moe.experts.parameters_per_expert()
        return self.num_parameters() - (self.moe.num_experts - self.moe.top_k) * per_expert

    # -- the forward path shared by training and inference ---------------------------------------
    def condition(
        self, obs: dict[str, torch.Tensor], override: RouterOverride | None = None, few_rows: bool = False
    ):
        """Observations of To steps -> (global condition (B, To*d), routing info or None).
        few_rows: the MoE's route for a few rows without gradient (MoE.forward)."""
        obs = {k: v[:, : self.config.n_obs_steps] for k, v in obs.items()}
        z = self.encoder(obs, self.normalizer)  # (B, To, d)
        routing = None
        if self.dense is not None:
            z = self.dense(z)
        if self.moe is not None:
            z, routing = self.moe(z, override, few_rows=few_rows)
        elif override is not None:
            raise ValueError(
                "a router override was given, but this policy has no MoE layer (config.moe is None)"
            )
        return z.flatten(1), routing

    def compute_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """batch: {"obs": {key: (B, To, ...)}, "action": (B, H, Da)} raw. Returns (loss, scalars to log):
        the loss terms, and for MoE-DP `expert_usage/<i>`, expert i's share of the top-k assignments."""
        actions = self.normalizer.normalize("action", batch["action"].float())
        with autocast(self.precision, actions.device):
            cond, routing = self.condition(batch["obs"])
        noise = torch.randn_like(actions)
        steps = torch.randint(
            0, self.config.diffusion.num_train_timesteps, (actions.shape[0],), device=actions.device
        )
        noisy = self.train_scheduler.add_noise(actions, noise, steps)
        with autocast(self.precision, actions.device):
            predicted = self.denoiser(noisy, steps, cond)
        diffusion_loss = F.mse_loss(predicted.float(), noise)
        loss, scalars = diffusion_loss, {"diffusion_loss": diffusion_loss}
        if routing is not None:
            moe = self.config.moe
            load = load_balance_loss(routing, moe.load_balance_fraction)
            entropy = entropy_loss(routing)  # the router's mean entropy, nats (ln N: uniform)
            loss = loss + moe.load_balance_weight * load + self.entropy_weight * entropy
            scalars |= {"load_balance_loss": load, "entropy_loss": entropy}
            scalars |= {
                f"expert_usage/{i:02d}": share for i, share in enumerate(expert_usage(routing).unbind())
            }
        scalars["loss"] = loss
        values = torch.stack(
            [v.detach().float() for v in scalars.values()]
        ).tolist()  # one device sync for all
        return loss, dict(zip(scalars, values))

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """The training forward pass (what DDP / Accelerate wrap): the same as compute_loss."""
        return self.compute_loss(batch)

    @torch.no_grad()
    def predict_action(
        self,
        obs: dict[str, torch.Tensor],
        override: RouterOverride | None = None,
        sampler: str | None = None,
        num_inference_steps: int | None = None,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> PolicyOutput:
        """Sample an action sequence for each of the B observation histories in `obs`.

        `self.fast_sampling` (default True) picks the sampler's fast path (policy/sampling.py):
        the denoiser's condition-only work (step embedding, every FiLM layer) for all K denoising
        steps in one batched pass, precomputed DDIM coefficients, film pass and trunk recorded
        with torch.jit.trace, the MoE's few-rows route, and on the CPU convolutions as matrix
        products. False runs the reference loop (a denoiser call and a diffusers step per
        denoising step); both give the same actions for the same noise, to float rounding.

        noise: the initial noise (B, H, Da), e.g. row i from episode i's own generator
        (`moedp.policy.runner`); None draws it from `generator`. DDIM (eta 0) is deterministic
        given it; DDPM also draws noise at every denoising step, from `generator`.

        NonFiniteError (a ValueError) for NaN / inf / huge values in `obs` or the actions."""
        check_finite(obs, "observation")
        sampler = sampler or self.config.diffusion.sampler
        if sampler not in self.samplers:
            raise ValueError(f"sampler must be one of {sorted(self.samplers)}, got {sampler!r}")
        steps = num_inference_steps or self.default_inference_steps(sampler)
        device = next(self.parameters()).device
        with autocast(self.precision, device):
            cond, routing = self.condition(obs, override, few_rows=self.fast_sampling)
        shape = (cond.shape[0], self.config.horizon, self.config.action_dim)
        if noise is None:
            noise = torch.randn(
                shape, generator=generator, device="cpu" if generator is None else generator.device
            )
        elif tuple(noise.shape) != shape:
            raise ValueError(
                f"noise must have shape {shape} (batch, horizon, action_dim), got {tuple(noise.shape)}"
            )
        x = noise.to(cond.device, torch.float32)
        denoise = self._denoise_fast if self.fast_sampling else self._denoise_reference
        x = denoise(x, cond, sampler, steps, generator)
        action_pred = self.normalizer.unnormalize("action", x)
        start = self.config.n_obs_steps - 1
        action = action_pred[:, start : start + self.config.n_action_steps]
        check_finite({"action": action_pred}, "predicted")  # e.g. from NaN weights: never to a robot
        return PolicyOutput(action, action_pred, routing.detach() if routing is not None else None)

    def _denoise_reference(
        self, x: torch.Tensor, cond: torch.Tensor, sampler: str, steps: int, generator: torch.Generator | None
    ) -> torch.Tensor:
        scheduler = self.samplers[sampler]
        scheduler.set_timesteps(steps)
        for t in scheduler.timesteps:
            t_batch = torch.full((x.shape[0],), int(t), device=cond.device, dtype=torch.long)
            with autocast(self.precision, cond.device):
                eps = self.denoiser(x, t_batch, cond).float()
            x = scheduler.step(eps, t, x, generator=generator).prev_sample
        return x

    def _denoise_fast(
        self, x: torch.Tensor, cond: torch.Tensor, sampler: str, steps: int, generator: torch.Generator | None
    ) -> torch.Tensor:
        scheduler = self.samplers[sampler]
        scheduler.set_timesteps(steps)
        timesteps = scheduler.timesteps
        b, k = x.shape[0], len(timesteps)
        # one pass for all K steps; row j * B + i is denoising step j, sample i
        steps_all, cond_all = timesteps.to(cond.device).repeat_interleave(b), cond.repeat(k, 1)
        if self.precision == "fp32":
            film, spec = recordings.film(self.denoiser, steps_all, cond_all)
            film = film(steps_all, cond_all)
            film_at = [[f[j * b : (j + 1) * b] for f in film] for j in range(k)]
            trunk = recordings.trunk(
                self.denoiser, spec, x, film_at[0], conv_as_matmul=x.device.type == "cpu"
            )
        else:  # a recording under autocast would keep the bf16 copy of the weights it saw as constants
            with autocast(self.precision, cond.device):
                film, spec = tree_flatten(self.denoiser.film(steps_all, cond_all))
            film_at = [[f[j * b : (j + 1) * b] for f in film] for j in range(k)]
            trunk = functools.partial(self._trunk_autocast, spec, x.device.type == "cpu")
        if sampler == "ddim":
            clip = scheduler.config.clip_sample_range if scheduler.config.clip_sample else None
            for j, (sqrt_beta, sqrt_alpha, sqrt_alpha_prev, sqrt_direction) in enumerate(
                self._ddim_table(steps)
            ):
                eps = trunk(x, film_at[j])
                x0 = (x - sqrt_beta * eps) / sqrt_alpha
                if clip is not None:
                    x0 = x0.clamp(-clip, clip)
                x = sqrt_alpha_prev * x0 + sqrt_direction * eps
            return x
        for j, t in enumerate(timesteps):
            x = scheduler.step(trunk(x, film_at[j]), t, x, generator=generator).prev_sample
        return x

    def _trunk_autocast(
        self, spec, conv_as_matmul: bool, x: torch.Tensor, film: list[torch.Tensor]
    ) -> torch.Tensor:
        """The denoiser's trunk in this policy's precision, its noise prediction in float32."""
        with autocast(self.precision, x.device):
            return self.denoiser.trunk(x, tree_unflatten(film, spec), conv_as_matmul).float()

    def _ddim_table(self, steps: int) -> list[tuple[torch.Tensor, ...]]:
        """ddim_coefficients for `steps`, computed once (they depend only on the fixed schedule)."""
        if steps not in self._ddim_tables:
            scheduler = self.samplers["ddim"]
            scheduler.set_timesteps(steps)
            self._ddim_tables[steps] = ddim_coefficients(scheduler)
        return self._ddim_tables[steps]

    def default_inference_steps(self, sampler: str) -> int:
        """Denoising steps used when a caller gives none: the config's for its own sampler,
        else all training steps for DDPM and 10 for DDIM."""
        d = self.config.diffusion
        if sampler == d.sampler and d.num_inference_steps:
            return d.num_inference_steps
        return d.num_train_timesteps if sampler == "ddpm" else DEFAULT_DDIM_STEPS

    # -- persistence -----------------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path, half: bool = False) -> None:
        """half: float tensors stored as float16 (half the size, for kept and shipped weights;
        `from_pretrained` casts them back to the model's float32)."""
        state = self.state_dict()
        if half:
            state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
        save_checkpoint(directory, self.config.to_dict(), state)

    def push_to_hub(self, repo_id: str, **kwargs) -> str:
        """Upload save_pretrained's files and a model card to the Hub model repo `repo_id`; returns
        the commit URL (moedp.hub.push_policy: private, token, revision, commit_message, half)."""
        return hub.push_policy(self, repo_id, **kwargs)

    @classmethod
    def from_pretrained(
        cls, directory: str | Path, map_location: str | torch.device = "cpu"
    ) -> "DiffusionPolicy":
        """directory: a policy folder, or a Hub repo id org/name[@revision] (moedp.hub.resolve_pretrained)."""
        directory = hub.resolve_pretrained(directory)
        config_dict, state = load_checkpoint(directory)
        try:
            config = PolicyConfig.from_dict(config_dict)
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"{Path(directory) / 'config.json'}: {e}") from None
        policy = cls(config)
        state = stack_per_expert_keys(state)  # weights written before the experts were stacked
        if policy.moe is not None:  # ... or before experts could be pruned
            state = default_pruned(state, "moe.", policy.moe.num_experts)
        check_state_dict(policy.state_dict(), state, str(Path(directory) / "model.safetensors"))
        policy.load_state_dict(state)
        return policy.to(map_location).eval()
