"""The dp_mlp baselines: DP plus one dense MLP where MoE-DP has its MoE layer."""

import pytest
import torch

from moedp.policy import DenseMlpConfig, DiffusionPolicy, MoEConfig, PolicyConfig
from moedp.training.config import TrainConfig
from moedp.training.presets import make_preset


def lowdim_policy(method: str, task: str = "table_cleanup", object_dim: int = 20) -> DiffusionPolicy:
    config = make_preset("cpu_lowdim", task, method).policy
    config.encoder.lowdim["object"] = object_dim
    torch.manual_seed(0)
    return DiffusionPolicy(config)


def linear_macs(module: torch.nn.Module) -> int:
    return sum(m.in_features * m.out_features for m in module.modules() if isinstance(m, torch.nn.Linear))


@pytest.mark.parametrize(
    "task", ["hammer_cleanup", "table_cleanup", "mug_cleanup"]
)  # top-2 of 8, of 16, top-4 of 16
def test_dp_mlp_has_the_moe_layers_active_compute(task):
    moe, dense = lowdim_policy("moe_dp", task).moe, lowdim_policy("dp_mlp", task).dense
    d = 9 + 20
    # per row, a top-k MoE runs k experts d -> 2d -> d (plus its router); the dense MLP one d -> 2kd -> d
    active = moe.top_k * sum(
        w[0].numel() for w in (moe.experts.weight_0, moe.experts.weight_1)
    )  # one expert's
    assert linear_macs(dense) == active == moe.top_k * 4 * d * d
    assert isinstance(dense.net[1], torch.nn.SiLU)  # the preset's expert activation


@pytest.mark.parametrize("task", ["hammer_cleanup", "table_cleanup"])
def test_dp_mlp_wide_has_about_the_moe_layers_parameters(task):
    moe, wide = lowdim_policy("moe_dp", task).moe, lowdim_policy("dp_mlp_wide", task).dense
    moe_params = sum(p.numel() for p in moe.parameters())
    wide_params = sum(p.numel() for p in wide.parameters())
    assert 0.97 < wide_params / moe_params <= 1.0


def test_dp_mlp_trains_and_predicts_without_routing():
    policy = lowdim_policy("dp_mlp")
    assert policy.moe is None and policy.dense is not None
    lowdim = policy.config.encoder.lowdim
    stats = {k: {"min": -torch.ones(d).numpy(), "max": torch.ones(d).numpy()} for k, d in lowdim.items()}
    stats["action"] = {"min": -torch.ones(7).numpy(), "max": torch.ones(7).numpy()}
    policy.fit_normalizer(stats)
    obs = {k: torch.randn(4, 2, d) for k, d in lowdim.items()}
    loss, logs = policy.compute_loss({"obs": obs, "action": torch.rand(4, 16, 7)})
    loss.backward()
    assert set(logs) == {"diffusion_loss", "loss"}
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.dense.parameters())
    out = policy.eval().predict_action(obs, num_inference_steps=2)
    assert out.action.shape == (4, 8, 7) and out.routing is None


def test_dense_and_moe_together_are_rejected():
    with pytest.raises(ValueError, match="moe and dense"):
        PolicyConfig(moe=MoEConfig(), dense=DenseMlpConfig())


def test_dp_mlp_config_round_trips_through_json():
    config = make_preset("cpu_lowdim", "kitchen_cleanup", "dp_mlp")
    again = TrainConfig.from_dict(config.to_dict())
    assert (
        again.policy.dense == DenseMlpConfig(hidden_factor=4, activation="silu") and again.policy.moe is None
    )
    assert again.method == "dp_mlp"
