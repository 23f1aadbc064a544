"""Training and checkpoints against faults: bad data stops training with the step and demos named,
a resume changes nothing silently and leaves no leftovers, checkpoints cannot be silently corrupted."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from moedp.cli import main as moedp
from moedp.data.hdf5 import write_dataset
from moedp.errors import DataError
from moedp.policy import CheckpointError, DiffusionPolicy
from moedp.policy.checkpoint import save_checkpoint
from moedp.run_folder import resolve_checkpoint
from moedp.training.checkpoint import find_checkpoint
from moedp.training.config import TrainConfig
from moedp.training.trainer import Trainer, TrainingError

from helpers import synthetic_demo, write_synthetic
from test_faults_files import said
from test_train import losses, tiny_config

DEAD_PID = 2**22 + 12345  # above Linux's pid_max: no such process


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("data") / "demos.hdf5", lengths=(60, 50, 70))


def spoiled_dataset(path, where: str, value: float) -> str:
    demos = [synthetic_demo(n, i) for i, n in enumerate((60, 50, 70))]
    if where == "actions":
        demos[1]["actions"][7, 2] = value
    else:
        demos[1]["obs"][where][7, 0] = value
    write_dataset(
        path, demos, env_args={"env_name": "synthetic", "type": 1, "env_kwargs": {}}, subtask_names=["a", "b"]
    )
    return str(path)


@pytest.mark.parametrize("where, value", [("actions", np.nan), ("object", np.inf)])
def test_non_finite_data_is_refused_before_training_naming_key_and_demo(tmp_path, where, value):
    path = spoiled_dataset(tmp_path / "bad.hdf5", where, value)
    with pytest.raises(
        DataError, match=rf"holds NaN or inf values \({where}: 1 step\(s\) in demo\(s\) demo_1\)"
    ):
        Trainer(tiny_config(path), tmp_path / "run")
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.parametrize("where, value", [("actions", 1e30), ("object", -2e6)])
def test_absurd_magnitudes_are_refused_before_training_naming_key_and_demo(tmp_path, where, value):
    path = spoiled_dataset(tmp_path / "bad.hdf5", where, value)
    with pytest.raises(
        DataError,
        match=rf"holds values beyond \+-1e\+06 \({where}: 1 step\(s\) in demo\(s\) "
        rf"demo_1, up to {re.escape(f'{abs(value):.3g}')}\)",
    ):
        Trainer(tiny_config(path), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_first_non_finite_loss_stops_training_naming_step_and_demos(tmp_path, dataset):
    trainer = Trainer(
        tiny_config(dataset, ["optim.lr=1e30", "optim.warmup_steps=0", "optim.grad_clip_norm=0"]),
        tmp_path / "run",
    )  # diverges at once
    with pytest.raises(
        TrainingError,
        match=r"non-finite loss .* at step (\d+) \(epoch 0, batch \d+\); the batch's "
        r"windows come from demos \['demo_\d'.*\] of .*demos.hdf5",
    ):
        trainer.fit()
    assert trainer.step < 10
    assert not (tmp_path / "run" / "checkpoints").exists()  # nothing NaN was saved


def test_resume_refuses_a_conflicting_seed_or_set(tmp_path, dataset):
    run = tmp_path / "run"
    Trainer(tiny_config(dataset), run).fit(until_step=2)
    before = (run / "config.json").read_text()
    with pytest.raises(SystemExit, match="the run's seed is 0; --seed 3 would change it"):
        moedp(["train", "--resume", str(run), "--seed", "3"])
    with pytest.raises(SystemExit, match=r"--set would change the run's config \(optim.lr: 0.001 -> 0.5\)"):
        moedp(["train", "--resume", str(run), "--set", "optim.lr=0.5", "--set", "optim.batch_size=16"])
    assert (run / "config.json").read_text() == before
    # repeating the run's own values is fine
    assert (
        moedp(
            [
                "train",
                "--resume",
                str(run),
                "--seed",
                "0",
                "--set",
                "optim.batch_size=16",
                "--max-train-steps",
                "3",
            ]
        )
        == 0
    )


# --- a resume from a damaged or edited run folder: one line naming the file and key, nothing changed ---


def _edit_json(relative: str, change):
    def edit(run: Path) -> None:
        path = run / relative
        value = json.loads(path.read_text())
        change(value)
        path.write_text(json.dumps(value))

    return edit


def _write(relative: str, text: str):
    return lambda run: (run / relative).write_text(text)


STATE, CONFIG = "checkpoints/latest/train_state.json", "config.json"
DEEP = "[" * 100_000 + "]" * 100_000
BAD_RESUMES = {
    "train_state without step": (
        _edit_json(STATE, lambda s: s.pop("step")),
        rf"{STATE}: 'step' is missing; expected",
    ),
    "train_state without optimizer": (
        _edit_json(STATE, lambda s: s.pop("optimizer")),
        rf"{STATE}: 'optimizer' is missing; expected an object",
    ),
    'step="abc"': (
        _edit_json(STATE, lambda s: s.update(step="abc")),
        rf"{STATE}: 'step' is 'abc'; expected an integer",
    ),
    "step=-5": (
        _edit_json(STATE, lambda s: s.update(step=-5)),
        rf"{STATE}: 'step' is -5; expected an integer >= 0",
    ),
    "wall_time=NaN": (
        _edit_json(STATE, lambda s: s.update(wall_time=float("nan"))),
        rf"{STATE}: 'wall_time' is nan",
    ),
    "train_state nested 100k deep": (_write(STATE, DEEP), rf"{STATE}: JSON nested too deeply"),
    "train_state not JSON": (_write(STATE, '{"step": 3,'), rf"{STATE}: not valid JSON"),
    "optimizer naming a missing tensor": (
        _edit_json(STATE, lambda s: s["optimizer"]["state"]["0"].update(exp_avg={"__tensor__": "nope"})),
        rf"{STATE}: 'optimizer' does not describe .*optimizer.safetensors",
    ),
    'optim.lr="fast"': (
        _edit_json(CONFIG, lambda c: c["optim"].update(lr="fast")),
        r"config.json: config optim.lr: expected a number, got 'fast'",
    ),
    "policy.horizon missing": (
        _edit_json(CONFIG, lambda c: c["policy"].pop("horizon")),
        r"config.json: config policy.horizon: missing",
    ),
    "run config nested 100k deep": (_write(CONFIG, DEEP), r"config.json: JSON nested too deeply"),
    "changed architecture": (
        _edit_json(CONFIG, lambda c: c["policy"]["moe"].update(num_experts=8)),
        r"checkpoints/latest: does not fit the policy configured in .*config.json "
        r"\(moe\.pruned: \[16\] saved, \[8\] configured; .*; was the config changed",
    ),
    "policy config nested 100k deep": (
        _write("checkpoints/latest/policy/config.json", DEEP),
        r"policy/config.json: JSON nested too deeply",
    ),
    "latest without optimizer.safetensors": (
        lambda run: (run / "checkpoints/latest/optimizer.safetensors").unlink(),
        r"checkpoints/latest: incomplete training checkpoint \(no "
        r"optimizer.safetensors\); restore the files, or delete",
    ),
    "truncated weights": (
        lambda run: (run / "checkpoints/latest/model.safetensors").write_bytes(
            (run / "checkpoints/latest/model.safetensors").read_bytes()[:1000]
        ),
        r"model.safetensors: not a readable",
    ),
}


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory, dataset):
    run = tmp_path_factory.mktemp("resume") / "run"
    Trainer(tiny_config(dataset), run).fit(until_step=2)
    return run


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", list(BAD_RESUMES))
def test_a_bad_run_folder_is_one_line_on_resume_and_changes_nothing(case, trained_run, tmp_path, capsys):
    edit, message = BAD_RESUMES[case]
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    edit(run)
    before = _snapshot(run)
    status, text = said(["train", "--resume", str(run), "--max-train-steps", "3"], capsys)
    assert status == 1 and "\n" not in text and re.search(message, text), text
    assert _snapshot(run) == before


def test_resume_removes_stale_tmp_left_by_a_kill(tmp_path, dataset):
    run = tmp_path / "run"
    Trainer(tiny_config(dataset), run).fit(until_step=2)
    stale = [run / "checkpoints" / f".latest.{DEAD_PID}.tmp", run / f".config.json.{DEAD_PID}.tmp"]
    stale[0].mkdir()
    (stale[0] / "model.safetensors").write_bytes(b"half")
    stale[1].write_text("{")
    Trainer(TrainConfig.from_dict(json.loads((run / "config.json").read_text())), run, resume=True)
    assert not any(p.exists() for p in stale)
    assert not list(run.rglob("*.tmp"))


def test_latest_old_is_found_by_eval_and_serve(tmp_path, dataset):
    run = tmp_path / "run"
    Trainer(tiny_config(dataset), run).fit(until_step=2)
    (run / "checkpoints" / "latest").rename(run / "checkpoints" / "latest.old")  # killed between the renames
    assert resolve_checkpoint(run) == ("latest", run / "checkpoints" / "latest.old" / "policy")
    assert resolve_checkpoint(run, "latest")[1].parent.name == "latest.old"


def test_two_kills_at_every_rename_and_delete_of_the_publication_lose_no_checkpoint(tmp_path, dataset):
    """Real processes SIGKILLed through moedp.atomic's file-operation hook: every publication
    operation of a run's first two checkpoints x every one of its resume's recovery and next
    checkpoint, then a second resume to the end (tests/publication_kills.py)."""
    harness = Path(__file__).with_name("publication_kills.py")
    result = subprocess.run(
        [sys.executable, str(harness), dataset, str(tmp_path)], capture_output=True, text=True, timeout=900
    )
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.splitlines()[-1])
    assert report["failures"] == [], report["failures"][:3]
    # 2 operations publish the first checkpoint, 5 the second (the old copy's marker and folder go too);
    # each first kill is followed by one run per operation of the resume up to its next checkpoint
    assert report["first_run_kill_points"] >= 7 and report["pairs"] >= 7 * 6, report
    assert report["final_step"] == 8


def test_a_finished_temp_checkpoint_alone_is_resumed_not_removed(tmp_path, dataset, capsys):
    """The layout the issue's two kills left with the old publication: only `.latest.PID.tmp`."""
    run = tmp_path / "run"
    Trainer(tiny_config(dataset), run).fit(until_step=3)
    checkpoints = run / "checkpoints"
    finished = checkpoints / f".latest.{DEAD_PID}.tmp"
    os.replace(checkpoints / "latest", finished)
    (checkpoints / f".latest.{DEAD_PID + 1}.tmp").mkdir()  # and a half-written one beside it
    assert find_checkpoint(checkpoints) == finished
    capsys.readouterr()
    trainer = Trainer(TrainConfig.from_dict(json.loads((run / "config.json").read_text())), run, resume=True)
    assert trainer.step == 3
    assert sorted(p.name for p in checkpoints.iterdir()) == ["latest"]
    out = capsys.readouterr().out
    assert f"published .latest.{DEAD_PID}.tmp (step 3) as {checkpoints / 'latest'}" in out
    assert "starting from step 0" not in out


def test_the_newest_complete_copy_wins_and_older_ones_go(tmp_path, dataset):
    """latest.old at step 3, a finished temp folder at step 5 (killed before its renames), an older
    finished temp folder at step 3: the resume continues from 5 and keeps one copy."""
    run = tmp_path / "run"
    Trainer(tiny_config(dataset), run).fit(until_step=3)
    checkpoints = run / "checkpoints"
    shutil.copytree(checkpoints / "latest", tmp_path / "step3")
    config = TrainConfig.from_dict(json.loads((run / "config.json").read_text()))
    Trainer(config, run, resume=True).fit(until_step=5)
    newest = checkpoints / f".latest.{DEAD_PID}.tmp"
    os.replace(checkpoints / "latest", newest)
    shutil.copytree(tmp_path / "step3", checkpoints / "latest.old")
    shutil.copytree(tmp_path / "step3", checkpoints / f".latest.{DEAD_PID + 1}.tmp")
    assert find_checkpoint(checkpoints) == newest
    assert Trainer(config, run, resume=True).step == 5
    assert sorted(p.name for p in checkpoints.iterdir()) == ["latest"]


def test_stale_tmp_cleanup_keeps_a_complete_checkpoint(tmp_path, dataset):
    from moedp.atomic import remove_stale_tmp
    from moedp.training.checkpoint import is_complete

    run = tmp_path / "run"
    Trainer(tiny_config(dataset), run).fit(until_step=2)
    checkpoints = run / "checkpoints"
    finished = checkpoints / f".latest.{DEAD_PID}.tmp"
    os.replace(checkpoints / "latest", finished)
    (checkpoints / f".best.{DEAD_PID}.tmp").mkdir()
    assert remove_stale_tmp(checkpoints, keep=is_complete) == [checkpoints / f".best.{DEAD_PID}.tmp"]
    assert is_complete(finished)


def test_metrics_and_tensorboard_after_a_resume_equal_the_uninterrupted_run(tmp_path, dataset, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.summary.writer import event_file_writer

    # the two resumes' event files get counters 9 and 10, which sort as text the wrong way round
    # whenever both open in the same second (it failed so when other tests had opened writers first)
    monkeypatch.setattr(event_file_writer, "_global_uid", event_file_writer.AtomicCounter(7))

    extra = ["log.every_steps=4", "log.tensorboard=true"]
    full = tmp_path / "full"
    Trainer(tiny_config(dataset, extra), full).fit(until_step=16)

    run = tmp_path / "run"
    Trainer(tiny_config(dataset, extra), run).fit(until_step=6)  # checkpoint mid log window
    saved = tmp_path / "checkpoint_at_6"
    shutil.copytree(run / "checkpoints" / "latest", saved)
    config = TrainConfig.from_dict(json.loads((run / "config.json").read_text()))
    Trainer(config, run, resume=True).fit(until_step=10)  # logs steps 7..10, then "killed":
    shutil.rmtree(run / "checkpoints" / "latest")
    shutil.copytree(saved, run / "checkpoints" / "latest")  # its step-10 checkpoint never made it
    Trainer(config, run, resume=True).fit(until_step=16)
    opened = [int(p.name.split(".")[3]) for p in sorted((run / "tb").iterdir())]
    assert opened == sorted(set(opened)), opened  # one second per resume: name order is time order

    got, reference = losses(run), losses(full)
    assert sorted(got) == sorted(reference) == [4, 8, 12, 16]
    for step in reference:  # the window over steps 5-8 straddles the resume
        assert got[step] == pytest.approx(reference[step], rel=1e-5, abs=1e-7), step

    def tb_losses(run_dir):
        events = EventAccumulator(str(run_dir / "tb"))
        events.Reload()
        return [(e.step, e.value) for e in events.Scalars("train/loss")]

    assert [s for s, _ in tb_losses(run)] == [4, 8, 12, 16]  # no duplicate points
    np.testing.assert_allclose([v for _, v in tb_losses(run)], [v for _, v in tb_losses(full)], rtol=1e-5)


@pytest.fixture
def saved_policy(tmp_path):
    from test_serve import tiny_policy

    path = tmp_path / "policy"
    tiny_policy().save_pretrained(path)
    return path


def test_a_flipped_byte_in_the_tensor_data_is_caught(saved_policy):
    weights = saved_policy / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-100] ^= 0x01  # inside the last tensor's data, past the header
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="does not match its checksum"):
        DiffusionPolicy.from_pretrained(saved_policy)


def test_non_finite_weights_are_refused_on_load(saved_policy, tmp_path):
    policy = DiffusionPolicy.from_pretrained(saved_policy)
    with torch.no_grad():
        next(policy.denoiser.parameters())[0] = float("nan")
    policy.save_pretrained(tmp_path / "nan")
    with pytest.raises(
        CheckpointError, match=r"non-finite values \(NaN or inf\) in 1 tensor\(s\): denoiser\."
    ):
        DiffusionPolicy.from_pretrained(tmp_path / "nan")


def test_zero_action_steps_are_refused_on_load(saved_policy, tmp_path):
    policy = DiffusionPolicy.from_pretrained(saved_policy)
    config = {**policy.config.to_dict(), "n_action_steps": 0}
    save_checkpoint(tmp_path / "zero", config, policy.state_dict())
    with pytest.raises(CheckpointError, match="n_action_steps and action_dim must be >= 1"):
        DiffusionPolicy.from_pretrained(tmp_path / "zero")
