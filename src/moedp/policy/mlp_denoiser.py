"""MlpDenoiser: a residual MLP over the whole flattened action sequence, with FiLM conditioning
on (diffusion step embedding, observation features). A deviation from Diffusion Policy, offered
for CPU-scale low-dim training: one step costs a fraction of the UNet's (docs/cpu_recipe.md).
Same interface as ConditionalUnet1D: (noisy actions (B, H, Da), steps (B,), cond) -> noise.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import torch
from torch import nn

from moedp.policy.activations import make_activation
from moedp.policy.config import MlpDenoiserConfig
from moedp.policy.unet import SinusoidalStepEmbedding


class FiLMResidualMlpBlock(nn.Module):
    """LayerNorm -> Linear -> FiLM(condition) -> activation -> Linear, added to the input."""

    def __init__(self, dim: int, film_dim: int, activation: str = "mish"):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.fc1, self.fc2 = nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.film = nn.Sequential(make_activation(activation, "mlp.activation"), nn.Linear(film_dim, 2 * dim))
        self.act = make_activation(activation, "mlp.activation")

    def forward(self, h: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        return self.modulated(h, self.film_terms(film))

    def film_terms(self, film: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(1 + scale, bias), each (B, dim), from the FiLM input."""
        scale, bias = self.film(film).chunk(2, dim=-1)
        return 1 + scale, bias

    def modulated(self, h: torch.Tensor, terms: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        gain, bias = terms
        return h + self.fc2(self.act(self.fc1(self.norm(h)) * gain + bias))


class MlpDenoiser(nn.Module):
    def __init__(self, action_dim: int, horizon: int, cond_dim: int, config: MlpDenoiserConfig):
        super().__init__()
        e, d, act = config.step_embed_dim, config.hidden_dim, config.activation
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(e),
            nn.Linear(e, 4 * e),
            make_activation(act, "mlp.activation"),
            nn.Linear(4 * e, e),
        )
        film_dim = e + cond_dim
        self.inp = nn.Linear(horizon * action_dim + film_dim, d)
        self.blocks = nn.ModuleList(FiLMResidualMlpBlock(d, film_dim, act) for _ in range(config.num_blocks))
        self.head = nn.Sequential(
            nn.LayerNorm(d), make_activation(act, "mlp.activation"), nn.Linear(d, horizon * action_dim)
        )

    def film(self, steps: torch.Tensor, cond: torch.Tensor) -> list:
        """[the FiLM input, each block's FiLM (1 + scale, bias)] for diffusion steps (B,) and
        condition (B, cond_dim): the work that does not depend on the noisy actions."""
        return list(self.film_terms(steps, cond))

    def film_terms(self, steps: torch.Tensor, cond: torch.Tensor) -> Iterator:
        """`film`, computed as `trunk` asks for it: training keeps the order of operations (and so
        the order in which gradients are summed) of a block computing its own FiLM."""
        film = torch.cat([self.step_encoder(steps), cond], dim=-1)
        yield film
        for block in self.blocks:
            yield block.film_terms(film)

    def forward(self, actions: torch.Tensor, steps: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """actions: (B, H, Da) noisy; steps: (B,) diffusion steps; cond: (B, cond_dim) -> noise (B, H, Da)."""
        return self.trunk(actions, self.film_terms(steps, cond))

    def trunk(self, actions: torch.Tensor, film: Iterable, conv_as_matmul: bool = False) -> torch.Tensor:
        """The denoiser given `film(steps, cond)` (conv_as_matmul: the UNet's flag; no convolutions here)."""
        terms = iter(film)
        h = self.inp(torch.cat([actions.flatten(1), next(terms)], dim=-1))
        for block in self.blocks:
            h = block.modulated(h, next(terms))
        return self.head(h).view_as(actions)


def build(config, cond_dim: int) -> MlpDenoiser:
    """The registered builder (moedp.policy.denoisers)."""
    return MlpDenoiser(config.action_dim, config.horizon, cond_dim, config.mlp)
