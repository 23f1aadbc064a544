"""The adaptive MoE inside one run (training/adaptive_moe.py): pruning, entropy steering, resume."""

import json

import pytest
import torch

from moedp.errors import ConfigError
from moedp.policy import DiffusionPolicy
from moedp.policy.config import MoEConfig
from moedp.policy.moe import MoE, RoutingInfo, load_balance_loss
from moedp.training.config import TrainConfig, apply_overrides
from moedp.training.presets import make_preset
from moedp.training.trainer import Trainer

from helpers import write_synthetic

TINY = [
    "optim.batch_size=16",
    "optim.num_epochs=3",
    "optim.warmup_steps=2",
    "log.every_steps=1",
    "log.checkpoint_every_steps=1000",
    "threads=1",
    "eval.every_epochs=0",
    "data.filter_key=null",
]
ADAPTIVE = [
    "adaptive.every_steps=5",
    "adaptive.prune_share=0.9",
    "adaptive.prune_until=0.5",
    "adaptive.target_entropy=0.2",
    "adaptive.entropy_gain=2.0",
]


def config_for(dataset, extra=(), method="moe_dp") -> TrainConfig:
    config = make_preset("cpu_lowdim", None, method)
    config.data.dataset = str(dataset)
    return TrainConfig.from_dict(apply_overrides(config.to_dict(), [*TINY, *extra]))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("data") / "demos.hdf5", lengths=(60, 50, 70))


def test_pruned_experts_get_no_probability_and_are_never_run():
    torch.manual_seed(0)
    moe = MoE(8, MoEConfig(num_experts=6, top_k=2))
    moe.prune([0, 3])
    assert moe.active_experts == [1, 2, 4, 5]
    _, routing = moe(torch.randn(64, 8))
    assert (
        torch.all(routing.probs[:, [0, 3]] == 0)
        and not torch.isin(routing.indices, torch.tensor([0, 3])).any()
    )
    with pytest.raises(ValueError, match="would leave at most top_k = 2 experts"):
        moe.prune([1, 2])


def test_load_balance_counts_only_the_experts_the_router_may_pick():
    # a router uniform over 4 of 8 experts is perfectly balanced: the loss is at its floor, 1
    logits = torch.full((40, 8), float("-inf"))
    logits[:, :4] = 0.0
    logits[torch.arange(40), torch.arange(40) % 4] = 1e-3  # argmax spread evenly over the four
    probs = logits.softmax(-1)
    routing = RoutingInfo(logits, probs, probs.topk(2).indices, probs.topk(2).values)
    assert load_balance_loss(routing).item() == pytest.approx(1.0, abs=1e-3)


def test_weights_saved_before_pruning_existed_load_with_no_expert_pruned(tmp_path):
    config = make_preset("cpu_lowdim", None, "moe_dp").policy
    config.encoder.lowdim["object"] = 10
    policy = DiffusionPolicy(config)
    state = {k: v for k, v in policy.state_dict().items() if not k.endswith("moe.pruned")}
    policy.moe.pruned[:3] = True
    policy.load_state_dict(state)
    assert not policy.moe.pruned.any()


def test_a_run_prunes_unused_experts_steers_beta_and_saves_both(tmp_path, dataset):
    run = tmp_path / "adaptive"
    trainer = Trainer(config_for(dataset, ADAPTIVE), run)
    beta0 = trainer.adaptive.entropy_weight
    trainer.fit()
    summary = json.loads((run / "summary.json").read_text())["adaptive"]
    history = trainer.adaptive.history
    assert [h["step"] for h in history] == list(range(5, trainer.total_steps + 1, 5))
    # an untrained router is near uniform: experts below 0.9 of a uniform share go, down to top_k + 1,
    # and only until half of the budget
    assert 3 <= summary["active_experts"] < 16 and summary["pruned"]
    assert all("pruned" not in h for h in history if h["step"] > 0.5 * trainer.total_steps)
    # its entropy is above the 0.2 target, so beta rises
    assert history[0]["entropy"] > 0.2 and summary["entropy_weight"] > beta0
    saved = DiffusionPolicy.from_pretrained(run / "checkpoints" / "latest" / "policy")
    assert saved.moe.active_experts == [i for i in range(16) if i not in summary["pruned"]]
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert lines[-1]["adaptive/active_experts"] == summary["active_experts"]


def test_a_resumed_adaptive_run_decides_and_trains_as_the_uninterrupted_one(tmp_path, dataset):
    full = tmp_path / "full"
    Trainer(config_for(dataset, ADAPTIVE), full).fit()
    part = tmp_path / "part"
    Trainer(config_for(dataset, [*ADAPTIVE, "log.checkpoint_every_steps=7"]), part).fit(until_step=7)
    config = TrainConfig.from_dict(json.loads((part / "config.json").read_text()))
    resumed = Trainer(config, part, resume=True)
    assert resumed.step == 7 and resumed.adaptive.history[0]["step"] == 5
    resumed.fit()

    def read(run):
        lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        return {
            m["step"]: (m["train/loss"], m.get("adaptive/entropy_weight")) for m in lines if "train/loss" in m
        }

    a, b = read(full), read(part)
    assert sorted(a) == sorted(b)
    for step in a:
        assert b[step][0] == pytest.approx(a[step][0], rel=1e-5, abs=1e-7), step
        assert b[step][1] == pytest.approx(a[step][1]), step
    assert (
        json.loads((part / "summary.json").read_text())["adaptive"]
        == json.loads((full / "summary.json").read_text())["adaptive"]
    )


def test_adaptive_settings_are_refused_for_a_policy_without_experts(tmp_path, dataset):
    with pytest.raises(ConfigError, match="adaptive.* adapts the MoE layer; this method has none"):
        Trainer(config_for(dataset, ADAPTIVE, method="dp"), tmp_path / "dp")
    with pytest.raises(ConfigError, match=r"adaptive.target_entropy must be in \(0, 1\)"):
        Trainer(
            config_for(dataset, ["adaptive.every_steps=5", "adaptive.target_entropy=2"]), tmp_path / "bad"
        )
