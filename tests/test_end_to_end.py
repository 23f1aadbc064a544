"""Collect real demos, train MoE-DP and DP briefly with periodic evaluation, evaluate again from
the CLI: every file of the pipeline is there with the expected schema."""

import json

import numpy as np
import pytest

from moedp.cli import main as moedp
from moedp.demos.collect import collect

TASK = "pick_two_cubes"


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / f"{TASK}.hdf5"
    collect(TASK, episodes=2, out=path, workers=1, seed=0, progress=False)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("method", ["moe_dp", "dp"])
def test_collect_train_evaluate(tmp_path, demos, method):
    run = tmp_path / method
    sets = [
        "optim.batch_size=32",
        "optim.num_epochs=2",
        "optim.max_steps=60",
        "optim.warmup_steps=10",
        "log.every_steps=10",
        "policy.unet.down_dims=[16,32]",
        "eval.every_epochs=1",
        "eval.episodes=1",
        "eval.workers=1",
        "eval.max_steps=24",
    ]
    args = [
        "train",
        "--task",
        TASK,
        "--dataset",
        str(demos),
        "--policy",
        method,
        "--preset",
        "cpu_lowdim",
        "--out",
        str(run),
    ] + [a for s in sets for a in ("--set", s)]
    assert moedp(args) == 0

    config = json.loads((run / "config.json").read_text())
    assert (
        config["task"] == TASK and config["policy"]["encoder"]["lowdim"]["object"] > 0
    )  # inferred from data
    assert (config["policy"]["moe"] is None) == (method == "dp")
    summary = json.loads((run / "summary.json").read_text())
    conditions = {"nominal", "disturbed:green_cube", "disturbed:red_cube"}
    assert summary["evaluations"] >= 1 and set(summary["max_success"]) == conditions
    for name in ("latest", "best"):
        assert (run / "checkpoints" / name / "policy" / "model.safetensors").is_file()
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("train/diffusion_loss" in m for m in metrics)
    assert any("eval/nominal/success_rate" in m for m in metrics)
    assert any(run.glob("tb/events.out.tfevents.*"))
    # training you can watch: an evaluation video per condition, and (MoE-DP) the router in TensorBoard
    videos = sorted(p.name for p in run.glob("eval/epoch_*/videos/*.mp4"))
    assert {v.split("_ep")[0] for v in videos} == {c.replace(":", "-") for c in conditions}
    if method == "moe_dp":
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        events = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0, "histograms": 0})
        events.Reload()
        experts = config["policy"]["moe"]["num_experts"]
        shares = [events.Scalars(f"train/expert_usage/{i:02d}")[-1].value for i in range(experts)]
        assert sum(shares) == pytest.approx(1.0, abs=1e-3) and max(shares) < 1.0
        assert "train/expert_usage" in events.Tags()["histograms"]
        entropy = [e.value for e in events.Scalars("train/entropy_loss")]  # the router's mean entropy
        assert entropy and all(0 < h <= np.log(experts) + 1e-3 for h in entropy)

    out = tmp_path / f"{method}-eval"
    assert (
        moedp(
            [
                "eval",
                "--run",
                str(run),
                "--checkpoint",
                "latest",
                "--episodes",
                "1",
                "--condition",
                "both",
                "--workers",
                "1",
                "--max-episode-steps",
                "16",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    report = json.loads((out / "eval.json").read_text())
    episodes = report["episodes"]
    assert {e["condition"] for e in episodes} == conditions
    for e in episodes:
        assert {"success", "steps", "subtasks_completed", "disturbance_fired", "failure"} <= set(e)
    routing = np.load(out / "routing.npz")
    assert "ep0_steps" in routing.files
    assert ("ep0_probs" in routing.files) == (method == "moe_dp")
