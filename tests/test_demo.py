"""`moedp demo` on the weights shipped in the package, and its input checks."""

import json

import pytest

from moedp.apps.demo import BUNDLED, BUNDLED_TASK
from moedp.cli import main as moedp
from moedp.evaluation.loop import conditions_for, eval_seed


def test_bundled_weights_are_a_dp_and_an_moe_dp_of_the_same_task():
    from moedp.policy import DiffusionPolicy

    dp, moe = (DiffusionPolicy.from_pretrained(BUNDLED / name) for name in ("dp", "moe_dp"))
    assert not dp.config.is_moe and moe.config.is_moe
    assert (
        dp.config.encoder == moe.config.encoder and dp.config.unet == moe.config.unet
    )  # only the MoE differs
    assert all(p.dtype.is_floating_point and p.dtype != __import__("torch").float16 for p in moe.parameters())


@pytest.mark.slow
def test_demo_writes_videos_timeline_and_table(tmp_path):
    out = tmp_path / "moedp-demo"
    out.mkdir()
    (out / "results.md").write_text("an earlier demo\n")  # replaced, as `make demo` does on a second run
    assert (
        moedp(
            [
                "demo",
                "--episodes",
                "1",
                "--workers",
                "1",
                "--max-episode-steps",
                "24",
                "--out",
                str(out),
                "--overwrite",
            ]
        )
        == 0
    )
    table = (out / "results.md").read_text()
    assert table.startswith(f"# moedp demo: {BUNDLED_TASK}")
    assert "| policy | condition | success | recovered |" in table
    assert (
        "| condition | episode | scene seed | DP | MoE-DP |" in table
    )  # one row per episode, the same scene
    disturbed = conditions_for(BUNDLED_TASK, "disturbed")[0]
    for name in (
        "results.md",
        "results.json",
        "dp_vs_moe_dp_disturbed.mp4",
        "moe_dp_nominal_vs_disturbed.mp4",
        "timeline_moe_dp_disturbed.png",
    ):
        assert (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    assert set(results["results"]) == {"DP", "MoE-DP"}
    assert results["conditions"] == ["nominal", disturbed]
    # the scene seeds are those of `moedp eval --seed 0`'s first episodes, paired across conditions
    seeds = [(e["condition"], e["seed"]) for e in results["episodes"]["MoE-DP"]]
    assert seeds == [("nominal", eval_seed(0, 0)), (disturbed, eval_seed(0, 0))]
    assert not (out / ".raw").exists()  # raw frames are removed


def test_demo_rejects_a_folder_that_is_not_a_checkpoint(tmp_path, capsys):
    from helpers import exit_status

    status, err = exit_status(["demo", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "out")], capsys)
    assert status == 2 and "a policy folder (config.json + model.safetensors) or a run folder" in err
    assert not (tmp_path / "out").exists()


def test_demo_needs_a_task_for_a_bare_policy_folder(tmp_path, capsys):
    from helpers import exit_status

    status, err = exit_status(
        ["demo", "--checkpoint", str(BUNDLED / "dp"), "--out", str(tmp_path / "out")], capsys
    )
    assert status == 2 and "--task is needed" in err


def test_demo_rejects_an_unknown_condition(tmp_path, capsys):
    from helpers import exit_status

    status, err = exit_status(
        ["demo", "--condition", "disturbed:blue_cube", "--out", str(tmp_path / "out")], capsys
    )
    assert status == 2 and "disturbed:blue_cube" in err
