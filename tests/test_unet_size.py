"""Our ConditionalUnet1D has exactly Diffusion Policy's parameter count in DP's own settings
(step embedding 128, kernel 5, 8 groups, FiLM scale and bias), counted here layer by layer from
DP's architecture: a larger UNet than DP's would make our DP baseline a different network."""

import pytest

from moedp.policy.config import UnetConfig
from moedp.policy.unet import ConditionalUnet1D


def conv_block(i: int, o: int, k: int) -> int:  # Conv1d + GroupNorm (weight, bias)
    return i * o * k + o + 2 * o


def film_residual_block(i: int, o: int, cond: int, k: int) -> int:
    residual = i * o + o if i != o else 0
    return conv_block(i, o, k) + conv_block(o, o, k) + cond * 2 * o + 2 * o + residual


def dp_unet_parameters(
    action_dim: int, global_cond: int, down_dims: tuple[int, ...], step_embed: int = 128, k: int = 5
) -> int:
    e = step_embed
    total = e * 4 * e + 4 * e + 4 * e * e + e  # the diffusion-step MLP
    cond = e + global_cond
    dims = [action_dim, *down_dims]
    pairs = list(zip(dims[:-1], dims[1:]))
    for n, (i, o) in enumerate(pairs):  # down: two blocks, then a stride-2 conv except at the bottom
        total += film_residual_block(i, o, cond, k) + film_residual_block(o, o, cond, k)
        total += 0 if n == len(pairs) - 1 else o * o * 3 + o
    total += 2 * film_residual_block(dims[-1], dims[-1], cond, k)  # middle
    for i, o in reversed(pairs[1:]):  # up: skip concat in, two blocks, a transposed conv (always)
        total += film_residual_block(2 * o, i, cond, k) + film_residual_block(i, i, cond, k) + i * i * 4 + i
    return total + conv_block(down_dims[0], down_dims[0], k) + down_dims[0] * action_dim + action_dim


@pytest.mark.parametrize(
    "down_dims,cond_dim",
    [((512, 1024, 2048), 274), ((512, 1024, 2048), 512), ((256, 512, 1024), 60), ((64, 128, 256), 60)],
)
def test_unet_parameter_count_equals_diffusion_policys(down_dims, cond_dim):
    ours = ConditionalUnet1D(7, cond_dim, UnetConfig(down_dims=down_dims))
    assert sum(p.numel() for p in ours.parameters()) == dp_unet_parameters(7, cond_dim, down_dims)


def test_the_default_step_embedding_is_dps_128():
    assert UnetConfig().step_embed_dim == 128
    # the class default of DP's code (256) would add 4.06 M parameters at (512, 1024, 2048)
    extra = dp_unet_parameters(7, 274, (512, 1024, 2048), step_embed=256) - dp_unet_parameters(
        7, 274, (512, 1024, 2048)
    )
    assert 4.0e6 < extra < 4.1e6
