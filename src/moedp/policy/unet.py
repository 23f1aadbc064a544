"""ConditionalUnet1D: the denoiser of Diffusion Policy (Chi et al.), temporal convolutions over
the action sequence with FiLM conditioning on (diffusion step embedding, observation features).

`forward` = `trunk(actions, film(steps, cond))`: `film` is all the work that does not depend on the
noisy actions, so the sampler computes it once per action chunk for every denoising step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator

import torch
import torch.nn.functional as F
from torch import nn

from moedp.policy.config import UnetConfig


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000) * torch.arange(half, device=steps.device) / (half - 1))
        angles = steps.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def conv_as_matmul(conv: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """conv(x) for an nn.Conv1d / nn.ConvTranspose1d (or nn.Identity) on (B, C, L), as one matrix
    product: the same sums in another order (equal to float rounding). The sampler's CPU path: at
    batch 1 aten's conv1d takes its slow im2col route, 2-6x slower for the UNet's widths."""
    if isinstance(conv, nn.Identity):
        return x
    (k,), (stride,), (pad,) = conv.kernel_size, conv.stride, conv.padding
    if isinstance(conv, nn.ConvTranspose1d):
        b, c, length = x.shape  # each input step adds k outputs, `stride` apart: fold
        columns = torch.mm(x.transpose(1, 2).reshape(b * length, c), conv.weight.view(c, -1))  # (B*L, O*k)
        columns = columns.view(b, length, -1).transpose(1, 2)  # (B, O*k, L)
        out_length = (length - 1) * stride - 2 * pad + k
        out = F.fold(columns, (1, out_length), (1, k), stride=(1, stride), padding=(0, pad))
        return out.view(b, conv.out_channels, out_length) + conv.bias.view(-1, 1)
    # no arithmetic on shapes here: the sampler records this with torch.jit.trace
    windows = (F.pad(x, (pad, pad)) if pad else x).unfold(2, k, stride)  # (B, C, L', k)
    columns = windows.transpose(1, 2).flatten(2)  # (B, L', C * k)
    return F.linear(columns, conv.weight.flatten(1), conv.bias).transpose(1, 2)


def apply_conv(conv: nn.Module, x: torch.Tensor, as_matmul: bool) -> torch.Tensor:
    return conv_as_matmul(conv, x) if as_matmul else conv(x)


class ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int):
        super().__init__(
            nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_ch),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor, conv_as_matmul: bool = False) -> torch.Tensor:
        conv, norm, act = self
        return act(norm(apply_conv(conv, x, conv_as_matmul)))


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; the condition predicts a per-channel scale and bias between them."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.conv1 = ConvBlock(in_ch, out_ch, kernel_size, n_groups)
        self.conv2 = ConvBlock(out_ch, out_ch, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.residual = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.modulated(x, self.film_terms(cond))

    def film_terms(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(scale, bias), each (B, out_ch, 1), from the condition."""
        return self.film(cond).unsqueeze(-1).chunk(2, dim=1)

    def modulated(
        self, x: torch.Tensor, terms: tuple[torch.Tensor, torch.Tensor], conv_as_matmul: bool = False
    ) -> torch.Tensor:
        scale, bias = terms
        h = self.conv2(scale * self.conv1(x, conv_as_matmul) + bias, conv_as_matmul)
        return h + apply_conv(self.residual, x, conv_as_matmul)


class ConditionalUnet1D(nn.Module):
    def __init__(self, action_dim: int, cond_dim: int, config: UnetConfig):
        super().__init__()
        k, g, dims = config.kernel_size, config.n_groups, list(config.down_dims)
        e = config.step_embed_dim
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(e), nn.Linear(e, 4 * e), nn.Mish(), nn.Linear(4 * e, e)
        )
        film_dim = e + cond_dim
        block = lambda i, o: FiLMResidualBlock(i, o, film_dim, k, g)  # noqa: E731

        pairs = list(zip([action_dim] + dims[:-1], dims))
        self.down = nn.ModuleList()
        for level, (i, o) in enumerate(pairs):
            last = level == len(pairs) - 1
            resample = nn.Identity() if last else nn.Conv1d(o, o, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([block(i, o), block(o, o), resample]))
        self.mid = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        self.up = nn.ModuleList()
        # one up level per down-sampling; the finest skip is not concatenated (as in DP)
        for i, o in reversed(pairs[1:]):
            upsample = nn.ConvTranspose1d(i, i, 4, stride=2, padding=1)
            self.up.append(nn.ModuleList([block(2 * o, i), block(i, i), upsample]))
        self.head = nn.Sequential(ConvBlock(dims[0], dims[0], k, g), nn.Conv1d(dims[0], action_dim, 1))

    def film_blocks(self) -> list[FiLMResidualBlock]:
        """Every FiLM block, in the order `trunk` applies them."""
        return [
            m for level in (*self.down, self.mid, *self.up) for m in level if isinstance(m, FiLMResidualBlock)
        ]

    def film(self, steps: torch.Tensor, cond: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Each block's FiLM (scale, bias) for diffusion steps (B,) and condition (B, cond_dim)."""
        return list(self.film_terms(steps, cond))

    def film_terms(
        self, steps: torch.Tensor, cond: torch.Tensor
    ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """`film`, computed as `trunk` asks for it: training keeps the order of operations (and so
        the order in which gradients are summed) of a block computing its own FiLM."""
        film = torch.cat([self.step_encoder(steps), cond], dim=-1)
        return (block.film_terms(film) for block in self.film_blocks())

    def forward(self, actions: torch.Tensor, steps: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """actions: (B, H, Da) noisy; steps: (B,) diffusion steps; cond: (B, cond_dim) -> noise (B, H, Da)."""
        return self.trunk(actions, self.film_terms(steps, cond))

    def trunk(
        self,
        actions: torch.Tensor,
        film: Iterable[tuple[torch.Tensor, torch.Tensor]],
        conv_as_matmul: bool = False,
    ) -> torch.Tensor:
        """The denoiser given `film(steps, cond)`; conv_as_matmul: every convolution as a matrix
        product (the sampler's CPU path)."""
        terms = iter(film)
        x = actions.transpose(1, 2)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2.modulated(
                block1.modulated(x, next(terms), conv_as_matmul), next(terms), conv_as_matmul
            )
            skips.append(x)
            x = apply_conv(downsample, x, conv_as_matmul)
        for block in self.mid:
            x = block.modulated(x, next(terms), conv_as_matmul)
        for block1, block2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = block2.modulated(
                block1.modulated(x, next(terms), conv_as_matmul), next(terms), conv_as_matmul
            )
            x = apply_conv(upsample, x, conv_as_matmul)
        head, out = self.head
        return apply_conv(out, head(x, conv_as_matmul), conv_as_matmul).transpose(1, 2)


def build(config, cond_dim: int) -> ConditionalUnet1D:
    """The registered builder (moedp.policy.denoisers): the UNet halves the horizon at each level."""
    levels = len(config.unet.down_dims) - 1
    if config.horizon % (2**levels):
        raise ValueError(
            f"horizon {config.horizon} must be divisible by 2**{levels} for down_dims {config.unet.down_dims}"
        )
    return ConditionalUnet1D(config.action_dim, cond_dim, config.unet)
