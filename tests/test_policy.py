"""DiffusionPolicy end to end on tiny configurations: shapes, losses, persistence, errors."""

import json

import numpy as np
import pytest
import torch

from moedp.policy import (
    CheckpointError,
    DiffusionConfig,
    DiffusionPolicy,
    EncoderConfig,
    MoEConfig,
    PolicyConfig,
    RouterOverride,
    UnetConfig,
)
from moedp.policy.checkpoint import CONFIG_FILE, WEIGHTS_FILE

LOWDIM = {"robot0_eef_pos": 3, "robot0_gripper_qpos": 2, "object": 6}


def tiny_config(cameras=(), moe=True, **kw) -> PolicyConfig:
    encoder = EncoderConfig(
        cameras=cameras, lowdim=dict(LOWDIM), backbone_width=0.125, num_keypoints=8, camera_feature_dim=16
    )
    return PolicyConfig(
        encoder=encoder,
        moe=MoEConfig(num_experts=4, top_k=2) if moe else None,
        unet=UnetConfig(down_dims=(16, 32), step_embed_dim=16),
        diffusion=DiffusionConfig(num_train_timesteps=20),
        **kw,
    )


def fake_obs(config: PolicyConfig, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = {
        k: torch.randn(batch, config.n_obs_steps, d, generator=g) for k, d in config.encoder.lowdim.items()
    }
    for cam in config.encoder.cameras:
        obs[cam] = torch.randint(
            0, 256, (batch, config.n_obs_steps, 84, 84, 3), generator=g, dtype=torch.uint8
        )
    return obs


def fitted(config: PolicyConfig) -> DiffusionPolicy:
    torch.manual_seed(0)
    policy = DiffusionPolicy(config)
    stats = {k: {"min": -np.ones(d), "max": np.ones(d) * 3} for k, d in config.encoder.lowdim.items()}
    stats["action"] = {"min": -np.ones(config.action_dim) * 0.5, "max": np.ones(config.action_dim) * 0.5}
    policy.fit_normalizer(stats)
    return policy


@pytest.mark.parametrize(
    "cameras", [(), ("agentview_image", "robot0_eye_in_hand_image")], ids=["lowdim", "image"]
)
@pytest.mark.parametrize("sampler,steps", [("ddpm", None), ("ddim", 5)])
def test_predict_action_shapes(cameras, sampler, steps):
    config = tiny_config(cameras)
    policy = fitted(config).eval()
    out = policy.predict_action(fake_obs(config, 3), sampler=sampler, num_inference_steps=steps)
    assert out.action.shape == (3, config.n_action_steps, 7)
    assert out.action_pred.shape == (3, config.horizon, 7)
    assert out.routing.probs.shape == (3, config.n_obs_steps, 4)
    assert out.routing.indices.shape == (3, config.n_obs_steps, 2)
    # clipped samples in [-1, 1] map back into the action range given to the normaliser
    assert out.action_pred.abs().max() <= 0.5 + 1e-5
    torch.testing.assert_close(
        out.action, out.action_pred[:, config.n_obs_steps - 1 : config.n_obs_steps - 1 + 8]
    )


def test_loss_has_aux_terms_for_moe_only_and_backpropagates():
    config = tiny_config()
    policy = fitted(config).train()
    batch = {"obs": fake_obs(config, 4), "action": torch.rand(4, 16, 7) - 0.5}
    loss, logs = policy.compute_loss(batch)
    m = config.moe
    expected = (
        logs["diffusion_loss"]
        + m.load_balance_weight * logs["load_balance_loss"]
        + m.entropy_weight * logs["entropy_loss"]
    )
    assert logs["loss"] == pytest.approx(expected, rel=1e-5)
    loss.backward()
    assert policy.moe.router.weight.grad.abs().sum() > 0
    dp = fitted(tiny_config(moe=False)).train()
    _, dp_logs = dp.compute_loss(batch)
    assert set(dp_logs) == {"diffusion_loss", "loss"}


def test_zero_aux_weights_give_plain_diffusion_loss():
    config = tiny_config()
    config.moe.load_balance_weight = config.moe.entropy_weight = 0.0  # the ablation variant "N"
    policy = fitted(config)
    _, logs = policy.compute_loss({"obs": fake_obs(config, 4), "action": torch.zeros(4, 16, 7)})
    assert logs["loss"] == pytest.approx(logs["diffusion_loss"])


def test_override_reaches_the_policy_and_changes_actions():
    config = tiny_config()
    policy = fitted(config).eval()
    with torch.no_grad():  # make the experts' outputs differ a lot so the actions must differ
        for i in range(policy.moe.num_experts):
            policy.moe.experts.bias_1[i].fill_(3.0 * i)
    obs = fake_obs(config, 2)
    routed = policy.predict_action(obs, generator=torch.Generator().manual_seed(1))
    forced = policy.predict_action(
        obs, RouterOverride.expert(3, 4), generator=torch.Generator().manual_seed(1)
    )
    assert forced.routing.overridden and (forced.routing.indices == 3).all()
    assert not torch.allclose(routed.action, forced.action)


def test_dp_rejects_an_override():
    policy = fitted(tiny_config(moe=False))
    with pytest.raises(ValueError, match="no MoE layer"):
        policy.predict_action(fake_obs(policy.config, 1), RouterOverride.expert(0, 4))


def test_normaliser_maps_data_range_to_unit_interval():
    policy = fitted(tiny_config())
    x = torch.tensor([[-0.5] * 7, [0.5] * 7])
    torch.testing.assert_close(
        policy.normalizer.normalize("action", x), torch.tensor([[-1.0] * 7, [1.0] * 7])
    )
    torch.testing.assert_close(
        policy.normalizer.unnormalize("action", policy.normalizer.normalize("action", x)), x
    )


@pytest.mark.parametrize("cameras", [(), ("agentview_image",)], ids=["lowdim", "image"])
def test_save_load_round_trip_gives_identical_actions(tmp_path, cameras):
    config = tiny_config(cameras)
    policy = fitted(config).eval()
    obs = fake_obs(config, 2)
    before = policy.predict_action(obs, generator=torch.Generator().manual_seed(7)).action
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = DiffusionPolicy.from_pretrained(tmp_path / "ckpt")
    after = loaded.predict_action(obs, generator=torch.Generator().manual_seed(7)).action
    torch.testing.assert_close(before, after, rtol=0, atol=0)
    assert loaded.config == config
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == [CONFIG_FILE, WEIGHTS_FILE]


def test_truncated_weights_give_a_clear_error(tmp_path):
    fitted(tiny_config()).save_pretrained(tmp_path)
    weights = tmp_path / WEIGHTS_FILE
    weights.write_bytes(weights.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="model.safetensors: not a readable safetensors file"):
        DiffusionPolicy.from_pretrained(tmp_path)


def test_missing_file_names_it(tmp_path):
    fitted(tiny_config()).save_pretrained(tmp_path)
    (tmp_path / CONFIG_FILE).unlink()
    with pytest.raises(CheckpointError, match="config.json: file not found"):
        DiffusionPolicy.from_pretrained(tmp_path)


def test_config_from_another_run_names_the_difference(tmp_path):
    fitted(tiny_config()).save_pretrained(tmp_path / "a")
    other = tiny_config()
    other.moe.num_experts = 8
    fitted(other).save_pretrained(tmp_path / "b")
    (tmp_path / "a" / CONFIG_FILE).write_bytes((tmp_path / "b" / CONFIG_FILE).read_bytes())
    with pytest.raises(CheckpointError, match=r"moe\.num_experts: 4 in the weights vs 8 in config.json"):
        DiffusionPolicy.from_pretrained(tmp_path / "a")


def test_unknown_config_key_is_named(tmp_path):
    fitted(tiny_config()).save_pretrained(tmp_path)
    config = json.loads((tmp_path / CONFIG_FILE).read_text())
    config["moe"]["num_expert"] = 3
    with pytest.raises(ValueError, match=r"moe\.num_expert"):
        PolicyConfig.from_dict(config)


def test_bad_observation_shape_is_named():
    policy = fitted(tiny_config(("agentview_image",)))
    obs = fake_obs(policy.config, 1)
    obs["object"] = obs["object"][..., :4]
    with pytest.raises(ValueError, match="'object': expected last dimension 6, got 4"):
        policy.predict_action(obs)
    del obs["agentview_image"]
    with pytest.raises(KeyError, match="agentview_image"):
        policy.predict_action(obs)


def test_dp_and_moe_dp_parameter_counts_at_paper_config_within_5_percent():
    moe = DiffusionPolicy(PolicyConfig()).num_parameters()
    dp = DiffusionPolicy(PolicyConfig(moe=None)).num_parameters()
    print(f"paper image config: MoE-DP {moe / 1e6:.2f}M, DP {dp / 1e6:.2f}M parameters")
    assert abs(moe - dp) / dp <= 0.05


def test_lowdim_key_order_survives_save_and_a_reordered_config_is_rejected(tmp_path):
    policy = fitted(tiny_config())
    policy.save_pretrained(tmp_path)
    assert list(DiffusionPolicy.from_pretrained(tmp_path).config.encoder.lowdim) == list(LOWDIM)
    config = json.loads((tmp_path / CONFIG_FILE).read_text())
    config["encoder"]["lowdim"] = dict(sorted(config["encoder"]["lowdim"].items()))
    (tmp_path / CONFIG_FILE).write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match="encoder.lowdim: keys in order"):
        DiffusionPolicy.from_pretrained(tmp_path)


@pytest.mark.parametrize("activation", ["mish", "silu"])
def test_mlp_denoiser_learns_a_fixed_batch_and_round_trips(tmp_path, activation):
    from moedp.policy import MlpDenoiserConfig

    config = tiny_config(
        denoiser="mlp",
        mlp=MlpDenoiserConfig(hidden_dim=64, num_blocks=2, step_embed_dim=16, activation=activation),
    )
    config.moe.activation = activation
    policy = fitted(config)
    assert not any("denoiser.down" in k for k in policy.state_dict())  # no UNet inside
    used = {type(m) for m in policy.modules()} & {torch.nn.Mish, torch.nn.SiLU}
    assert used == {torch.nn.Mish if activation == "mish" else torch.nn.SiLU}
    batch = {"obs": fake_obs(config, 16), "action": torch.rand(16, config.horizon, config.action_dim) - 0.5}
    optim = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    losses = []
    for step in range(60):
        torch.manual_seed(step % 4)  # the same few noise draws again and again: the loss must fall
        loss, logs = policy.compute_loss(batch)
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(logs["diffusion_loss"])
    assert np.mean(losses[-8:]) < 0.7 * np.mean(losses[:8])
    policy.eval()
    before = policy.predict_action(
        batch["obs"], sampler="ddim", num_inference_steps=5, generator=torch.Generator().manual_seed(3)
    ).action
    policy.save_pretrained(tmp_path / "mlp")
    loaded = DiffusionPolicy.from_pretrained(tmp_path / "mlp")
    assert loaded.config.denoiser == "mlp" and loaded.config == config
    after = loaded.predict_action(
        batch["obs"], sampler="ddim", num_inference_steps=5, generator=torch.Generator().manual_seed(3)
    ).action
    torch.testing.assert_close(before, after, rtol=0, atol=0)


def test_activation_defaults_to_mish_and_a_bad_name_is_named():
    from moedp.policy import MlpDenoiserConfig

    data = tiny_config(denoiser="mlp").to_dict()
    del data["mlp"]["activation"], data["moe"]["activation"]  # configs written before the option
    config = PolicyConfig.from_dict(data)
    assert config.mlp.activation == "mish" and config.moe.activation == "mish"
    with pytest.raises(ValueError, match=r"mlp.activation must be one of \['mish', 'silu'\], got 'tanh'"):
        DiffusionPolicy(
            tiny_config(denoiser="mlp", mlp=MlpDenoiserConfig(hidden_dim=32, num_blocks=1, activation="tanh"))
        )


def test_config_without_a_denoiser_key_is_a_unet_policy():
    data = tiny_config().to_dict()
    del data["denoiser"], data["mlp"]  # a config.json written before the MLP denoiser existed
    assert PolicyConfig.from_dict(data).denoiser == "unet"
    with pytest.raises(ValueError, match="denoiser must be one of unet, mlp"):
        tiny_config(denoiser="transformer")
