"""Mixed precision (policy/precision.py): the choice `auto` makes, bf16 against fp32 on the same
weights and noise, and the precision a run and an evaluation record."""

import json

import numpy as np
import pytest
import torch

from moedp.policy import DiffusionPolicy
from moedp.policy.precision import PrecisionError, cpu_bf16_flags, resolve_precision
from moedp.training.config import TrainConfig
from moedp.training.trainer import Trainer

from helpers import write_synthetic

BUNDLED = __import__("moedp.apps.demo", fromlist=["BUNDLED"]).BUNDLED


def _cpuinfo(tmp_path, name: str, flags: str) -> str:
    path = tmp_path / name
    path.write_text(
        "processor\t: 0\nflags\t\t: fpu sse2 avx2 "
        f"{flags}\n\nprocessor\t: 1\nflags\t\t: fpu sse2 avx2 {flags}\n"
    )
    return str(path)


def test_auto_takes_bf16_only_where_the_cpu_has_it(tmp_path):
    with_bf16 = _cpuinfo(tmp_path, "with_bf16", "avx512f avx512_bf16")
    without = _cpuinfo(tmp_path, "without", "avx512f")
    assert resolve_precision("auto", "cpu", with_bf16) == (
        "bf16",
        "precision=auto: bf16 (CPU flag avx512_bf16)",
    )
    chosen, note = resolve_precision("auto", "cpu", without)
    assert chosen == "fp32" and "neither avx512_bf16 nor amx_bf16" in note
    assert resolve_precision("fp32", "cpu", with_bf16)[0] == "fp32"
    chosen, note = resolve_precision("bf16", "cpu", without)  # asked for: granted, with a warning
    assert chosen == "bf16" and "emulated" in note
    with pytest.raises(PrecisionError, match="auto, fp32, bf16"):
        resolve_precision("fp16", "cpu")
    # sampling on a CPU: the fp32 fast path beats bf16 at rollout batch sizes, so auto keeps fp32
    assert resolve_precision("auto", "cpu", with_bf16, purpose="inference")[0] == "fp32"
    assert resolve_precision("bf16", "cpu", with_bf16, purpose="inference")[0] == "bf16"


def test_this_machine_reads_its_own_flags():
    flags = open("/proc/cpuinfo").read()
    expected = "bf16" if ("avx512_bf16" in flags or "amx_bf16" in flags) else "fp32"
    assert resolve_precision("auto", "cpu")[0] == expected
    assert bool(cpu_bf16_flags()) == (expected == "bf16")


@pytest.mark.parametrize("method", ["dp", "moe_dp"])
def test_bf16_and_fp32_actions_of_the_same_weights_and_noise_agree(method):
    """The bundled kitchen_cleanup weights, observations drawn inside their normaliser's range.
    bf16 keeps 8 bits of mantissa: ~0.4 % per product, compounded over 10 DDIM steps; the bound
    below is in normalised action units ([-1, 1] over the demos' range)."""
    policy = DiffusionPolicy.from_pretrained(BUNDLED / method)
    g = torch.Generator().manual_seed(0)
    obs = {}
    for key, dim in policy.config.encoder.lowdim.items():
        lo = getattr(policy.normalizer, f"{key}__min")
        hi = getattr(policy.normalizer, f"{key}__max")
        obs[key] = lo + (hi - lo) * torch.rand(8, policy.config.n_obs_steps, dim, generator=g)
    noise = torch.randn(8, policy.config.horizon, policy.config.action_dim, generator=g)
    actions, routes = {}, {}
    for precision in ("fp32", "bf16"):
        out = policy.set_precision(precision).predict_action(obs, noise=noise)
        actions[precision] = policy.normalizer.normalize("action", out.action_pred)
        routes[precision] = out.routing
    difference = (actions["bf16"] - actions["fp32"]).abs()
    assert difference.max() < 0.15 and difference.mean() < 0.02, (difference.max(), difference.mean())
    assert not torch.equal(actions["bf16"], actions["fp32"])  # bf16 did run
    if method == "moe_dp":  # the router runs in float32 whatever the precision: the same experts, nearly
        agree = (routes["bf16"].indices == routes["fp32"].indices).float().mean()
        assert agree > 0.9


def test_a_bf16_run_records_its_precision_and_trains(tmp_path):
    dataset = write_synthetic(tmp_path / "demos.hdf5", lengths=(40, 30))
    from moedp.training.config import apply_overrides
    from moedp.training.presets import make_preset

    config = make_preset("cpu_lowdim", None, "moe_dp")
    config.data.dataset = dataset
    sets = [
        "optim.batch_size=16",
        "optim.max_steps=6",
        "log.every_steps=2",
        "threads=1",
        "eval.every_epochs=0",
        "data.filter_key=null",
        "precision=auto",
    ]
    config = TrainConfig.from_dict(apply_overrides(config.to_dict(), sets))
    run = tmp_path / "run"
    summary = Trainer(config, run).fit()
    chosen = resolve_precision("auto", "cpu")[0]
    assert summary["precision"] == chosen
    assert json.loads((run / "config.json").read_text())["precision"] == chosen  # resolved, not "auto"
    losses = [json.loads(line)["train/loss"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(losses) == 3 and np.isfinite(losses).all()
    policy = DiffusionPolicy.from_pretrained(run / "checkpoints" / "latest" / "policy")
    assert all(p.dtype == torch.float32 for p in policy.parameters())  # master weights stay float32


def test_unknown_precision_in_a_config_is_refused():
    with pytest.raises(ValueError, match="precision must be one of auto, fp32, bf16, got 'half'"):
        TrainConfig(precision="half")
