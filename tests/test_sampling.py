"""The sampler's fast path (predict_action with fast_sampling) against the reference loop: the
same actions for the same noise, for UNet, MLP and image policies, DP and MoE-DP, DDIM and DDPM;
and its parts: DDIM coefficients, convolutions as matrix products, the MoE's few-rows route, the
trace recordings (weight updates followed, one per batch size, no policy kept alive)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from moedp.policy import (
    DiffusionConfig,
    DiffusionPolicy,
    EncoderConfig,
    MlpDenoiserConfig,
    MoEConfig,
    PolicyConfig,
    UnetConfig,
)
from moedp.policy.sampling import ddim_coefficients
from moedp.policy.unet import conv_as_matmul

LOWDIM = {"robot0_eef_pos": 3, "robot0_gripper_qpos": 2, "object": 6}
# float32 rounding: the fast path sums the same products in another order (convolutions as
# matrix products, FiLM layers batched over the denoising steps)
ATOL = 2e-5


def policy_for(denoiser: str = "unet", cameras=(), moe: bool = True) -> DiffusionPolicy:
    config = PolicyConfig(
        encoder=EncoderConfig(
            cameras=cameras, lowdim=dict(LOWDIM), backbone_width=0.125, num_keypoints=8, camera_feature_dim=16
        ),
        moe=MoEConfig(num_experts=4, top_k=2) if moe else None,
        denoiser=denoiser,
        unet=UnetConfig(down_dims=(16, 32, 64), step_embed_dim=16),
        mlp=MlpDenoiserConfig(hidden_dim=64, num_blocks=2, activation="silu"),
        diffusion=DiffusionConfig(num_train_timesteps=100, sampler="ddim", num_inference_steps=10),
    )
    torch.manual_seed(0)
    policy = DiffusionPolicy(config)
    stats = {k: {"min": -np.ones(d), "max": np.ones(d) * 3} for k, d in LOWDIM.items()}
    stats["action"] = {"min": -np.ones(7), "max": np.ones(7) * 2}
    policy.fit_normalizer(stats)
    return policy.eval()


def obs_for(policy: DiffusionPolicy, batch: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    obs = {k: torch.randn(batch, 2, d, generator=g) for k, d in LOWDIM.items()}
    for cam in policy.config.encoder.cameras:
        obs[cam] = torch.randint(0, 256, (batch, 2, 84, 84, 3), generator=g, dtype=torch.uint8)
    return obs


def both_paths(policy, obs, **kw):
    out = []
    for fast in (False, True):
        policy.fast_sampling = fast
        out.append(policy.predict_action(obs, generator=torch.Generator().manual_seed(7), **kw))
    return out


@pytest.mark.parametrize(
    "denoiser,cameras,moe",
    [("unet", (), True), ("unet", (), False), ("mlp", (), True), ("unet", ("agentview_image",), True)],
    ids=["unet-moe", "unet-dp", "mlp-moe", "image-moe"],
)
@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("sampler,steps", [("ddim", 10), ("ddpm", 20)])
def test_fast_path_gives_the_reference_actions_for_the_same_noise(
    denoiser, cameras, moe, batch, sampler, steps
):
    policy = policy_for(denoiser, cameras, moe)
    obs = obs_for(policy, batch)
    reference, fast = both_paths(policy, obs, sampler=sampler, num_inference_steps=steps)
    torch.testing.assert_close(fast.action_pred, reference.action_pred, atol=ATOL, rtol=0)
    torch.testing.assert_close(fast.action, reference.action, atol=ATOL, rtol=0)
    if moe:
        assert torch.equal(fast.routing.indices, reference.routing.indices)
    # different noise gives different actions (the comparison above is not vacuous)
    other = policy.predict_action(
        obs, sampler=sampler, num_inference_steps=steps, generator=torch.Generator().manual_seed(8)
    )
    assert (other.action_pred - fast.action_pred).abs().max() > 100 * ATOL


def test_fast_path_follows_weight_updates_in_place_and_new_weights():
    policy = policy_for("unet")
    obs = obs_for(policy, 1)
    before = both_paths(policy, obs)[1].action_pred
    with torch.no_grad():  # what EMA and load_state_dict do: in place
        for p in policy.denoiser.parameters():
            p.mul_(1.1)
    reference, fast = both_paths(policy, obs)
    assert (fast.action_pred - before).abs().max() > 100 * ATOL
    torch.testing.assert_close(fast.action_pred, reference.action_pred, atol=ATOL, rtol=0)
    policy.denoiser.head[1] = nn.Conv1d(16, 7, 1)  # a new parameter tensor
    reference, fast = both_paths(policy, obs)
    torch.testing.assert_close(fast.action_pred, reference.action_pred, atol=ATOL, rtol=0)


def test_ddim_coefficients_reproduce_diffusers_step_bit_for_bit():
    scheduler = policy_for("mlp").samplers["ddim"]
    scheduler.set_timesteps(10)
    g = torch.Generator().manual_seed(0)
    x, eps = torch.randn(2, 16, 7, generator=g), torch.randn(2, 16, 7, generator=g)
    for t, (sqrt_beta, sqrt_alpha, sqrt_alpha_prev, sqrt_direction) in zip(
        scheduler.timesteps, ddim_coefficients(scheduler)
    ):
        expected = scheduler.step(eps, t, x).prev_sample
        x0 = ((x - sqrt_beta * eps) / sqrt_alpha).clamp(-1, 1)
        assert torch.equal(sqrt_alpha_prev * x0 + sqrt_direction * eps, expected)


@pytest.mark.parametrize(
    "conv",
    [
        nn.Conv1d(8, 12, 5, padding=2),
        nn.Conv1d(8, 8, 3, stride=2, padding=1),
        nn.Conv1d(8, 12, 1),
        nn.ConvTranspose1d(8, 8, 4, stride=2, padding=1),
    ],
    ids=["k5", "stride2", "1x1", "transposed"],
)
def test_convolution_as_matrix_product_equals_the_convolution(conv):
    x = torch.randn(3, 8, 8)
    with torch.no_grad():
        torch.testing.assert_close(conv_as_matmul(conv, x), conv(x), atol=1e-5, rtol=0)


def test_fast_path_keeps_one_recording_per_batch_size():
    from moedp.policy.sampling import recordings

    policy = policy_for("mlp")
    for batch in (1, 2, 1, 2, 3):  # evaluation: the number of running envs changes
        policy.predict_action(obs_for(policy, batch))
    assert len(recordings._by_denoiser[policy.denoiser]) == 6  # film and trunk, 3 batch sizes


@pytest.mark.parametrize("override", [None, "experts"], ids=["router", "override"])
def test_moe_few_rows_route_equals_the_packed_dispatch(override):
    from moedp.policy.moe import MoE, RouterOverride

    torch.manual_seed(0)
    layer = MoE(12, MoEConfig(num_experts=6, top_k=2, activation="silu")).eval()
    forced = RouterOverride.experts({1: 0.7, 4: 0.3}, 6) if override else None
    z = torch.randn(2, 2, 12)
    with torch.no_grad():
        packed, routing = layer(z, forced)
        rows, routing_rows = layer(z, forced, few_rows=True)
    torch.testing.assert_close(rows, packed, atol=1e-6, rtol=0)
    assert torch.equal(routing.indices, routing_rows.indices)


def test_recordings_do_not_keep_a_policy_alive():
    import gc
    import weakref

    policy = policy_for("unet")
    policy.predict_action(obs_for(policy, 1))
    alive = weakref.ref(policy.denoiser)
    del policy
    gc.collect()
    assert alive() is None
