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
    ["eval", "--run", "r", "--steps", "0"], ["eval", "--run", "r", "--max-steps", "-3"],
    ["control", "--run", "r", "--episodes", "0"], ["control", "--run", "r", "--vlm-timeout", "0"],
    ["train", "--task", TASK, "--out", "r", "--max-steps", "0"], ["train", "--task", TASK, "--num-demos", "0"],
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
