"""The trainer on a small real hdf5 file: resume, kill-safety, overrides, multi-process."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from moedp.training.checkpoint import find_checkpoint
from moedp.training.config import TrainConfig, apply_overrides
from moedp.training.presets import make_preset
from moedp.training.trainer import Trainer, lr_at

from helpers import write_synthetic

TINY = [
    "optim.batch_size=16",
    "optim.num_epochs=3",
    "optim.warmup_steps=2",
    "log.every_steps=1",
    "log.checkpoint_every_steps=1000",
    "policy.unet.down_dims=[16,32]",
    "policy.unet.step_embed_dim=16",
    "threads=1",
    "eval.every_epochs=0",
    "data.filter_key=null",  # every demo: the window counts below assume all three
]


def tiny_config(dataset: str, extra=()) -> TrainConfig:
    config = make_preset("cpu_lowdim", None, "moe_dp")
    config.data.dataset = dataset
    return TrainConfig.from_dict(apply_overrides(config.to_dict(), [*TINY, *extra]))


def losses(run_dir: Path) -> dict[int, float]:
    lines = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return {m["step"]: m["train/loss"] for m in lines if "train/loss" in m}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("data") / "demos.hdf5", lengths=(60, 50, 70))


def test_lr_schedule_warms_up_then_decays_to_zero():
    assert lr_at(0, 1.0, 10, 100) == 0.0
    assert lr_at(10, 1.0, 10, 100) == pytest.approx(1.0)
    assert lr_at(55, 1.0, 10, 100) == pytest.approx(0.5)
    assert lr_at(100, 1.0, 10, 100) == pytest.approx(0.0, abs=1e-12)


def test_resume_continues_the_step_count_and_reproduces_the_losses(tmp_path, dataset):
    full = tmp_path / "full"
    Trainer(tiny_config(dataset), full).fit()
    reference = losses(full)
    total = max(reference)
    windows = sum(length - 16 + 7 + 1 + 1 for length in (60, 50, 70))  # DP padding: To-1 before, Ta-1 after
    assert total == 3 * (windows // 16)  # 3 epochs of full batches

    interrupted = tmp_path / "interrupted"
    stop = total // 2 + 1  # mid-epoch on purpose
    Trainer(tiny_config(dataset), interrupted).fit(until_step=stop)
    config = TrainConfig.from_dict(json.loads((interrupted / "config.json").read_text()))
    resumed = Trainer(config, interrupted, resume=True)
    assert resumed.step == stop
    resumed.fit()
    got = losses(interrupted)
    assert sorted(got) == sorted(reference)  # every step logged once, none repeated
    for step in range(stop + 1, total + 1):
        assert got[step] == pytest.approx(reference[step], rel=1e-5, abs=1e-7), f"step {step}"
    summary = json.loads((interrupted / "summary.json").read_text())
    assert summary["step"] == total and summary["epoch"] == 3


def per_expert_keys(state: dict) -> dict:
    """Stacked expert tensors -> the per-expert keys checkpoints had before ExpertStack."""
    out = {}
    for key, value in state.items():
        stem, _, leaf = key.rpartition(".")
        if stem.endswith("moe.experts"):
            kind, layer = leaf.split("_")
            out.update(
                {f"{stem}.{i}.{2 * int(layer)}.{kind}": value[i].clone() for i in range(value.shape[0])}
            )
        else:
            out[key] = value
    return out


def test_a_run_checkpointed_with_per_expert_weights_resumes_exactly(tmp_path, dataset):
    """Runs begun before the experts were stacked: weights, EMA and AdamW state are restacked."""
    from moedp.policy import DiffusionPolicy
    from moedp.training.checkpoint import load_training_checkpoint, save_training_checkpoint

    full, old = tmp_path / "full", tmp_path / "old"
    Trainer(tiny_config(dataset), full).fit()
    reference = losses(full)
    stop = max(reference) // 2
    Trainer(tiny_config(dataset), old).fit(until_step=stop)
    checkpoint = find_checkpoint(old / "checkpoints")
    model_state, optimizer_state, train_state = load_training_checkpoint(checkpoint)
    ema = DiffusionPolicy.from_pretrained(checkpoint / "policy")
    moe_params = [i for i, (name, _) in enumerate(ema.named_parameters()) if ".experts." in name]
    first, experts = moe_params[0], ema.moe.num_experts
    entries = [optimizer_state["state"][i] for i in range(len(optimizer_state["state"]))]
    stacked = entries[first : first + len(moe_params)]
    unstacked = [
        {k: v[e] if v.ndim else v.clone() for k, v in stacked[position].items()}
        for e in range(experts)
        for position in range(len(moe_params))
    ]
    entries = entries[:first] + unstacked + entries[first + len(moe_params) :]
    group = {**optimizer_state["param_groups"][0], "params": list(range(len(entries)))}

    class PerExpertPolicy:  # writes the EMA weights under the old keys
        def save_pretrained(self, directory):
            from moedp.policy.checkpoint import save_checkpoint

            save_checkpoint(directory, ema.config.to_dict(), per_expert_keys(ema.state_dict()))

    save_training_checkpoint(
        checkpoint,
        PerExpertPolicy(),
        per_expert_keys(model_state),
        {"state": dict(enumerate(entries)), "param_groups": [group]},
        train_state,
    )
    assert "moe.experts.0.0.weight" in load_training_checkpoint(checkpoint)[0]
    config = TrainConfig.from_dict(json.loads((old / "config.json").read_text()))
    Trainer(config, old, resume=True).fit()
    got = losses(old)
    for step in range(stop + 1, max(reference) + 1):
        assert got[step] == pytest.approx(reference[step], rel=1e-5, abs=1e-7), f"step {step}"


def test_interrupted_checkpoint_swap_falls_back_to_the_previous_one(tmp_path, dataset):
    run = tmp_path / "run"
    Trainer(tiny_config(dataset), run).fit(until_step=3)
    checkpoints = run / "checkpoints"
    os.replace(checkpoints / "latest", checkpoints / "latest.old")  # killed between the two renames
    (checkpoints / ".latest.123.tmp").mkdir()  # and a half-written new one
    assert find_checkpoint(checkpoints) == checkpoints / "latest.old"
    config = TrainConfig.from_dict(json.loads((run / "config.json").read_text()))
    assert Trainer(config, run, resume=True).step == 3


def test_set_rejects_unknown_keys_with_the_available_ones():
    config = make_preset("cpu_lowdim", "table_cleanup", "moe_dp").to_dict()
    with pytest.raises(ValueError, match=r"--set optim\.learning_rate: unknown key; optim has \[.*'lr'"):
        apply_overrides(config, ["optim.learning_rate=1"])
    with pytest.raises(ValueError, match="expected key=value"):
        apply_overrides(config, ["optim.lr"])
    dp = make_preset("cpu_lowdim", "table_cleanup", "dp").to_dict()
    with pytest.raises(ValueError, match="no MoE layer"):
        apply_overrides(dp, ["policy.moe.top_k=1"])
    assert apply_overrides(config, ["policy.moe.top_k=1"])["policy"]["moe"]["top_k"] == 1


def test_paper_preset_carries_table2_settings():
    moe = make_preset("paper_image", "kitchen", "moe_dp").policy.moe
    assert (moe.num_experts, moe.top_k, moe.load_balance_weight, moe.entropy_weight) == (16, 2, 0.1, 0.007)
    assert make_preset("paper_image", "hammer_cleanup", "moe_dp").policy.moe.num_experts == 8
    assert make_preset("paper_image", "kitchen", "dp").policy.moe is None
    assert make_preset("paper_image", "kitchen", "moe_dp").optim.batch_size == 128


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "moedp", "train", *args]


@pytest.mark.slow
def test_sigkill_at_any_moment_leaves_a_resumable_run(tmp_path, dataset):
    run = tmp_path / "run"
    sets = [a for s in TINY if not s.startswith("log.checkpoint") for a in ("--set", s)]
    sets += [
        "--set",
        "log.checkpoint_every_steps=1",
        "--set",
        "log.checkpoint_min_seconds=0",
        "--set",
        "optim.num_epochs=6",
    ]
    proc = subprocess.Popen(
        _cli("--dataset", dataset, "--out", str(run), *sets),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while (
        find_checkpoint(run / "checkpoints") is None
        or json.loads((find_checkpoint(run / "checkpoints") / "train_state.json").read_text())["step"] < 5
    ):
        assert proc.poll() is None and time.time() < deadline, "training ended before it could be killed"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # while it writes a checkpoint every step
    proc.wait()
    result = subprocess.run(_cli("--resume", str(run)), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["step"] == summary["total_steps"]


def free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.slow
def test_two_process_accelerate_run_keeps_replicas_identical(tmp_path, dataset):
    run = tmp_path / "run"
    accelerate = Path(sys.executable).with_name("accelerate")
    sets = [a for s in TINY for a in ("--set", s)]
    cmd = [
        str(accelerate),
        "launch",
        "--multi_gpu",
        "--num_processes",
        "2",
        "--num_machines",
        "1",
        "--mixed_precision",
        "no",
        "--dynamo_backend",
        "no",
        "--main_process_port",  # a free one: accelerate's default 29500 may be held by another job
        str(free_port()),
        "-m",
        "moedp",
        "train",
        "--dataset",
        dataset,
        "--out",
        str(run),
        *sets,
    ]
    result = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "CUDA_VISIBLE_DEVICES": ""}
    )
    assert result.returncode == 0, result.stderr[-2000:]
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    checksums = [m["replica_checksums"] for m in lines if "replica_checksums" in m]
    assert len(checksums) == 1 and len(checksums[0]) == 2
    assert checksums[0][0] == checksums[0][1]
    # two processes share each epoch: half the steps of a single-process run
    single = Trainer(tiny_config(dataset), tmp_path / "single")
    assert json.loads((run / "summary.json").read_text())["total_steps"] == 3 * (
        len(single.train_set) // 16 // 2
    )
