"""The sampler's fast path (DiffusionPolicy.predict_action with `fast_sampling`): what it
precomputes and caches so that a batch-1 action chunk costs a few kernel launches per denoising
step rather than hundreds of Python-level calls.

- `ddim_coefficients`: DDIM's per-step scalars, as diffusers computes them (the update is then
  four tensor ops, bit for bit diffusers' DDIMScheduler.step);
- `Recordings`: the denoiser's film pass and trunk recorded once per input shape with
  torch.jit.trace (neither has data-dependent control flow), which removes the Python overhead of
  ~60 modules per call. A recording shares the policy's parameters (in-place updates such as
  EMA's are seen); a new parameter tensor (`.to(device)`, a replaced module) records it again.

Figures: benchmarks/bench_speed.py, docs/cpu_recipe.md.
"""

from __future__ import annotations

import warnings
import weakref
from collections import OrderedDict

import torch
from torch import nn
from torch.utils._pytree import TreeSpec, tree_flatten, tree_unflatten


def ddim_coefficients(scheduler) -> list[tuple[torch.Tensor, ...]]:
    """Per timestep of a diffusers DDIMScheduler (after set_timesteps): (sqrt(1 - a_t), sqrt(a_t),
    sqrt(a_prev), sqrt(1 - a_prev - sigma^2)), computed as DDIMScheduler.step computes them (eta 0,
    epsilon prediction), so x_prev = c2 * clip((x - c0 * eps) / c1) + c3 * eps is its result."""
    if scheduler.config.prediction_type != "epsilon" or scheduler.config.thresholding:
        raise ValueError("the fast DDIM path supports epsilon prediction without thresholding")
    stride = scheduler.config.num_train_timesteps // scheduler.num_inference_steps
    out = []
    for t in scheduler.timesteps:
        prev = t - stride
        alpha = scheduler.alphas_cumprod[t]
        alpha_prev = scheduler.alphas_cumprod[prev] if prev >= 0 else scheduler.final_alpha_cumprod
        sigma = 0.0 * scheduler._get_variance(t, prev) ** 0.5  # eta = 0: deterministic
        out.append(((1 - alpha) ** 0.5, alpha**0.5, alpha_prev**0.5, (1 - alpha_prev - sigma**2) ** 0.5))
    return out


class _Trunk(nn.Module):
    """denoiser.trunk with the FiLM terms passed flat (what torch.jit.trace accepts)."""

    def __init__(self, denoiser: nn.Module, spec: TreeSpec, conv_as_matmul: bool):
        super().__init__()
        self.denoiser, self.spec, self.conv_as_matmul = denoiser, spec, conv_as_matmul

    def forward(self, x: torch.Tensor, flat: list[torch.Tensor]) -> torch.Tensor:
        return self.denoiser.trunk(x, tree_unflatten(list(flat), self.spec), self.conv_as_matmul)


class _Film(nn.Module):
    """denoiser.film, its nested output flattened (the nesting kept in `spec` while tracing)."""

    def __init__(self, denoiser: nn.Module):
        super().__init__()
        self.denoiser, self.spec = denoiser, None

    def forward(self, steps: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        flat, self.spec = tree_flatten(self.denoiser.film(steps, cond))
        return flat


class Recordings:
    """torch.jit.trace recordings of a denoiser's film / trunk, per (shapes, dtypes, devices,
    parameters): the least recently used of more than KEEP per denoiser is dropped."""

    KEEP = 8  # e.g. evaluation's batch of running envs goes 1 .. workers: one recording each

    def __init__(self):
        self._by_denoiser: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def film(self, denoiser: nn.Module, steps: torch.Tensor, cond: torch.Tensor):
        """(function (steps, cond) -> denoiser.film(steps, cond) flattened, the nesting)."""
        return self._get(denoiser, ("film",), lambda: _Film(denoiser), (steps, cond))

    def trunk(
        self,
        denoiser: nn.Module,
        spec: TreeSpec,
        x: torch.Tensor,
        flat: list[torch.Tensor],
        conv_as_matmul: bool,
    ):
        """Function (x, flat) -> denoiser.trunk(x, tree_unflatten(flat, spec), conv_as_matmul)."""
        traced, _ = self._get(
            denoiser,
            ("trunk", spec, conv_as_matmul),
            lambda: _Trunk(denoiser, spec, conv_as_matmul),
            (x, flat),
        )
        return traced

    def _get(self, denoiser: nn.Module, kind: tuple, wrapper, inputs: tuple):
        flat, _ = tree_flatten(inputs)
        key = (
            *kind,
            tuple((t.shape, t.dtype, t.device) for t in flat),
            tuple(p.data_ptr() for p in denoiser.parameters()),
        )
        cache = self._by_denoiser.setdefault(denoiser, OrderedDict())
        if key not in cache:
            module = wrapper().eval()
            with warnings.catch_warnings():  # deprecation notice, and GroupNorm's batch-size check
                warnings.simplefilter("ignore")
                traced = torch.jit.trace(module, inputs, check_trace=False)
            # the entry must not hold the denoiser (the weak key): the recording holds only its tensors
            cache[key] = traced, getattr(module, "spec", None)
            if len(cache) > self.KEEP:
                cache.popitem(last=False)
        cache.move_to_end(key)
        return cache[key]


recordings = Recordings()
