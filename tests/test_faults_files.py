"""Faults and bad input around files: nothing overwritten unasked, options validated up front,
run folders that survive a kill at any moment, checkpoints that cannot be silently corrupted."""

import time

import pytest

from moedp.cli import main as moedp
from moedp.collect import CollectError, collect
from moedp.data.hdf5 import DemoFile

TASK = "table_cleanup"


def test_collect_never_overwrites_unasked(tmp_path, capsys):
    out = tmp_path / "demos.hdf5"
    collect(TASK, 1, out, workers=1, seed=0, progress=False)
    before = out.read_bytes()
    assert moedp(["collect", "--task", TASK, "--episodes", "2", "--workers", "1", "--out", str(out)]) == 1
    assert f"{out} already exists; pass --overwrite to replace it" in capsys.readouterr().out
    assert out.read_bytes() == before
    collect(TASK, 2, out, workers=1, seed=1, progress=False, overwrite=True)
    with DemoFile(out) as f:
        assert len(f.demos) == 2


def test_collect_out_directory_fails_at_once(tmp_path):
    started = time.perf_counter()
    with pytest.raises(CollectError, match=f"--out {tmp_path} is a directory"):
        collect(TASK, 1, tmp_path, workers=1, progress=False)
    assert time.perf_counter() - started < 5  # before any episode ran


@pytest.mark.parametrize("argv", [
    ["collect", "--task", TASK, "--out", "x.hdf5", "--episodes", "0"],
    ["collect", "--task", TASK, "--out", "x.hdf5", "--episodes", "2", "--workers", "0"],
    ["collect", "--task", TASK, "--out", "x.hdf5", "--episodes", "2", "--max-attempts", "-1"],
    ["eval", "--run", "r", "--episodes", "0"], ["eval", "--run", "r", "--workers", "0"],
    ["eval", "--run", "r", "--num-inference-steps", "0"], ["eval", "--run", "r", "--max-episode-steps", "-3"],
    ["control", "--run", "r", "--episodes", "0"], ["control", "--run", "r", "--vlm-timeout", "0"],
    ["train", "--task", TASK, "--out", "r", "--max-train-steps", "0"], ["train", "--task", TASK, "--num-demos", "0"],
    ["serve", "--run", "r", "--idle-timeout-s", "0"], ["serve", "--run", "r", "--max-message-mb", "-1"],
])
def test_zero_or_negative_options_are_refused_up_front(argv, tmp_path, monkeypatch, capsys):
    option = next(a for a in reversed(argv) if a.startswith("--"))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exited:
        moedp(argv)
    assert exited.value.code == 2
    assert f"argument {option}: must be > 0" in capsys.readouterr().err.splitlines()[-1]
    assert list(tmp_path.iterdir()) == []


def test_eval_never_overwrites_an_earlier_evaluation_unasked(tmp_path, capsys):
    import json

    from test_serve import tiny_policy

    run = tmp_path / "run"
    tiny_policy().save_pretrained(run / "checkpoints" / "best" / "policy")
    (run / "config.json").write_text(json.dumps({"task": TASK, "eval": {"conditions": "nominal"}}))
    earlier = run / "eval" / "best-nominal" / "eval.json"
    earlier.parent.mkdir(parents=True)
    earlier.write_text('{"earlier": true}')
    assert moedp(["eval", "--run", str(run), "--episodes", "1"]) == 1
    assert f"{earlier} already exists; pass --overwrite" in capsys.readouterr().out
    assert earlier.read_text() == '{"earlier": true}'


# --- every command that writes a file or a folder: earlier output is replaced only with --overwrite ---------

def refusal(path, alternative=False) -> str:
    return f"{path} already exists; pass --overwrite to replace it" + (", or --out DIR" if alternative else "")


def test_analyze_never_overwrites_an_earlier_analysis_unasked(tmp_path, capsys):
    import json

    from helpers import write_synthetic
    from moedp.training.trainer import Trainer
    from test_train import tiny_config

    run = tmp_path / "run"
    dataset = write_synthetic(tmp_path / "demos.hdf5", lengths=(30, 25))
    Trainer(tiny_config(dataset, ["optim.max_steps=2", "policy.moe.num_experts=2"]), run).fit()
    earlier = run / "analysis" / "analysis.json"
    earlier.parent.mkdir()
    earlier.write_text('{"earlier": true}')
    capsys.readouterr()
    assert moedp(["analyze", "--run", str(run), "--timelines", "0"]) == 1
    assert capsys.readouterr().out.splitlines() == [f"moedp analyze: error: {refusal(earlier, True)}"]
    assert earlier.read_text() == '{"earlier": true}'
    assert sorted(p.name for p in earlier.parent.iterdir()) == ["analysis.json"]
    assert not (run / "skill_map.json").exists()  # refused before any work
    assert moedp(["analyze", "--run", str(run), "--timelines", "0", "--overwrite"]) == 0
    assert json.loads(earlier.read_text())["format"] == "moedp-analysis/1"


def test_replay_never_overwrites_a_video_unasked(tmp_path, capsys):
    from helpers import write_excerpt

    full = tmp_path / "full.hdf5"
    collect(TASK, 1, full, workers=1, seed=0, progress=False)
    dataset = tmp_path / "excerpt.hdf5"
    write_excerpt(full, dataset, steps=8)
    video = tmp_path / "replay.mp4"
    video.write_bytes(b"earlier")
    command = ["replay", str(dataset), "--video", str(video), "--size", "32", "--tolerance", "1"]
    assert moedp(command) == 1
    assert capsys.readouterr().out.splitlines() == [f"moedp replay: error: {refusal(video)}"]
    assert video.read_bytes() == b"earlier"
    assert moedp([*command, "--overwrite"]) == 0
    assert video.read_bytes()[4:8] == b"ftyp"  # an mp4 now
    assert sorted(p.name for p in tmp_path.iterdir()) == ["excerpt.hdf5", "full.hdf5", "replay.mp4"]


def test_demo_never_overwrites_an_earlier_demo_unasked(tmp_path, capsys):
    out = tmp_path / "moedp-demo"
    out.mkdir()
    (out / "results.md").write_text("earlier\n")
    started = time.perf_counter()
    assert moedp(["demo", "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines() == [f"moedp demo: {refusal(out / 'results.md', True)}"]
    assert time.perf_counter() - started < 5  # before any rollout
    assert (out / "results.md").read_text() == "earlier\n" and sorted(p.name for p in out.iterdir()) == ["results.md"]
    # --overwrite goes on to the work (here up to the check of the condition's name); the full
    # rollout over an earlier demo is tests/test_demo.py's slow test
    assert moedp(["demo", "--out", str(out), "--overwrite", "--condition", "disturbed:blue_cube"]) == 2
    assert "disturbed:blue_cube" in capsys.readouterr().err


def test_report_never_overwrites_an_earlier_page_unasked(tmp_path, capsys):
    from test_report import write_run

    write_run(tmp_path / "runs", "moe_dp", 0, {"final": {"nominal": 0.75}})
    out = tmp_path / "docs" / "results.md"
    out.parent.mkdir()
    out.write_text("earlier\n")
    command = ["report", str(tmp_path / "runs"), "--out", str(out)]
    assert moedp(command) == 2
    assert capsys.readouterr().err.splitlines() == [f"moedp report: {refusal(out)}"]
    assert out.read_text() == "earlier\n" and not (tmp_path / "docs" / "results_figures").exists()
    assert moedp([*command, "--overwrite"]) == 0
    assert "75.0 (1×50)" in out.read_text()
    out.unlink()  # the figures folder alone is earlier output too
    assert moedp(command) == 2
    assert capsys.readouterr().err.splitlines() == [f"moedp report: {refusal(tmp_path / 'docs' / 'results_figures')}"]
    assert not out.exists()
    assert moedp([*command, "--overwrite"]) == 0 and out.is_file()
