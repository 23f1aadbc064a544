"""Faults and bad input around files: nothing overwritten unasked, options validated up front,
run folders that survive a kill at any moment, checkpoints that cannot be silently corrupted, and a
full disk, a read-only folder or a truncated or malformed file answered in one line naming it."""

import contextlib
import json
import os
import re
import shutil
import subprocess
import time

import pytest

from moedp.cli import main as moedp
from moedp.data.hdf5 import DemoFile
from moedp.demos.collect import CollectError, collect

TASK = "table_cleanup"


def test_collect_never_overwrites_unasked(tmp_path, capsys):
    out = tmp_path / "demos.hdf5"
    collect(TASK, 1, out, workers=1, seed=0, progress=False)
    before = out.read_bytes()
    status, line = said(
        ["collect", "--task", TASK, "--episodes", "2", "--workers", "1", "--out", str(out)], capsys
    )
    assert (status, line) == (2, f"{out} already exists; pass --overwrite to replace it")
    assert out.read_bytes() == before
    collect(TASK, 2, out, workers=1, seed=1, progress=False, overwrite=True)
    with DemoFile(out) as f:
        assert len(f.demos) == 2


def test_collect_out_directory_fails_at_once(tmp_path):
    started = time.perf_counter()
    with pytest.raises(CollectError, match=f"--out {tmp_path} is a directory"):
        collect(TASK, 1, tmp_path, workers=1, progress=False)
    assert time.perf_counter() - started < 5  # before any episode ran


@pytest.mark.parametrize(
    "argv",
    [
        ["collect", "--task", TASK, "--out", "x.hdf5", "--episodes", "0"],
        ["collect", "--task", TASK, "--out", "x.hdf5", "--episodes", "2", "--workers", "0"],
        ["collect", "--task", TASK, "--out", "x.hdf5", "--episodes", "2", "--max-attempts", "-1"],
        ["eval", "--run", "r", "--episodes", "0"],
        ["eval", "--run", "r", "--workers", "0"],
        ["eval", "--run", "r", "--num-inference-steps", "0"],
        ["eval", "--run", "r", "--max-episode-steps", "-3"],
        ["control", "--run", "r", "--episodes", "0"],
        ["control", "--run", "r", "--vlm-timeout", "0"],
        ["train", "--task", TASK, "--out", "r", "--max-train-steps", "0"],
        ["train", "--task", TASK, "--num-demos", "0"],
        ["serve", "--run", "r", "--idle-timeout-s", "0"],
        ["serve", "--run", "r", "--max-message-mb", "-1"],
    ],
)
def test_zero_or_negative_options_are_refused_up_front(argv, tmp_path, monkeypatch, capsys):
    option = next(a for a in reversed(argv) if a.startswith("--"))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exited:
        moedp(argv)
    assert exited.value.code == 2
    assert re.search(
        rf"argument {option}: must be (a finite number )?> 0", capsys.readouterr().err.splitlines()[-1]
    )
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
    assert said(["eval", "--run", str(run), "--episodes", "1"], capsys) == (2, refusal(earlier, True))
    assert earlier.read_text() == '{"earlier": true}'


# --- every command that writes a file or a folder: earlier output is replaced only with --overwrite ---------


def refusal(path, alternative=False) -> str:
    return f"{path} already exists; pass --overwrite to replace it" + (
        ", or --out DIR" if alternative else ""
    )


def test_analyze_never_overwrites_an_earlier_analysis_unasked(tmp_path, capsys):
    import json

    from moedp.training.trainer import Trainer

    from helpers import write_synthetic
    from test_train import tiny_config

    run = tmp_path / "run"
    dataset = write_synthetic(tmp_path / "demos.hdf5", lengths=(30, 25))
    Trainer(tiny_config(dataset, ["optim.max_steps=2", "policy.moe.num_experts=2"]), run).fit()
    earlier = run / "analysis" / "analysis.json"
    earlier.parent.mkdir()
    earlier.write_text('{"earlier": true}')
    capsys.readouterr()
    assert said(["analyze", "--run", str(run), "--timelines", "0"], capsys) == (2, refusal(earlier, True))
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
    assert said(command, capsys) == (2, refusal(video))
    assert video.read_bytes() == b"earlier"
    assert moedp([*command, "--overwrite"]) == 0
    assert video.read_bytes()[4:8] == b"ftyp"  # an mp4 now
    assert sorted(p.name for p in tmp_path.iterdir()) == ["excerpt.hdf5", "full.hdf5", "replay.mp4"]


def test_demo_never_overwrites_an_earlier_demo_unasked(tmp_path, capsys):
    out = tmp_path / "moedp-demo"
    out.mkdir()
    (out / "results.md").write_text("earlier\n")
    started = time.perf_counter()
    assert said(["demo", "--out", str(out)], capsys) == (2, refusal(out / 'results.md', True))
    assert time.perf_counter() - started < 5  # before any rollout
    assert (out / "results.md").read_text() == "earlier\n" and sorted(p.name for p in out.iterdir()) == [
        "results.md"
    ]
    # --overwrite goes on to the work (here up to the check of the condition's name); the full
    # rollout over an earlier demo is tests/test_demo.py's slow test
    status, line = said(
        ["demo", "--out", str(out), "--overwrite", "--condition", "disturbed:blue_cube"], capsys
    )
    assert status == 2 and "disturbed:blue_cube" in line


def test_report_never_overwrites_an_earlier_page_unasked(tmp_path, capsys):
    from test_report import write_run

    write_run(tmp_path / "runs", "moe_dp", 0, {"final": {"nominal": 0.75}})
    out = tmp_path / "docs" / "results.md"
    out.parent.mkdir()
    out.write_text("earlier\n")
    command = ["report", str(tmp_path / "runs"), "--out", str(out)]
    assert said(command, capsys) == (2, refusal(out))
    assert out.read_text() == "earlier\n" and not (tmp_path / "docs" / "results_figures").exists()
    assert moedp([*command, "--overwrite"]) == 0
    assert "75.0 (1×50)" in out.read_text()
    out.unlink()  # the figures folder alone is earlier output too
    assert said(command, capsys) == (2, refusal(tmp_path / 'docs' / 'results_figures'))
    assert not out.exists()
    assert moedp([*command, "--overwrite"]) == 0 and out.is_file()


# --- a full disk, a read-only folder, truncated or malformed files: one line, nothing half-written -------


@contextlib.contextmanager
def small_file_system(path, size_bytes: int):
    """A real tmpfs of `size_bytes` at `path` (root only): writes past it fail with ENOSPC."""
    path.mkdir()
    mount = ["mount", "-t", "tmpfs", "-o", f"size={size_bytes}", "tmpfs", str(path)]
    if os.geteuid() != 0 or subprocess.run(mount, capture_output=True).returncode != 0:
        pytest.skip("mounting a small tmpfs (a real full file system) needs root")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


@contextlib.contextmanager
def read_only(path):
    """Make the folder `path` read-only for this process: a read-only remount of a tmpfs holding
    its files when root (root ignores permissions), else no write permission."""
    if os.geteuid() == 0:
        copy = path.with_name(path.name + ".files")
        shutil.move(path, copy)
        path.mkdir()
        if subprocess.run(["mount", "-t", "tmpfs", "tmpfs", str(path)], capture_output=True).returncode != 0:
            pytest.skip("cannot mount a tmpfs to make a read-only folder")
        try:
            shutil.copytree(copy, path, dirs_exist_ok=True)
            subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True)
            yield path
        finally:
            subprocess.run(["umount", "-l", str(path)], check=False)
    else:
        modes = {p: p.stat().st_mode for p in [path, *path.rglob("*")] if p.is_dir()}
        for p in modes:
            p.chmod(0o555)
        try:
            yield path
        finally:
            for p, mode in modes.items():
                p.chmod(mode)


def said(argv: list[str], capsys) -> tuple[int, str]:
    """(exit status, the error line without its `moedp COMMAND[: error]:` prefix) of `moedp argv` run
    in this process, whether the command raises its line or prints it and returns 1; no traceback."""
    capsys.readouterr()
    line = None
    try:
        status = moedp(argv)
    except SystemExit as exited:
        status, line = (1, exited.code) if isinstance(exited.code, str) else (exited.code, str(exited))
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    if line is None or line == str(status):
        lines = (out + err).strip().splitlines()
        line = lines[-1] if lines else ""
    return status, re.sub(r"^moedp [\w-]+(?: --[\w-]+)?: (?:error: )?(?:--resume: )?", "", line)


def tree(folder) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def train_argv(dataset, out, *extra) -> list[str]:
    from test_train import TINY

    sets = [*TINY, "log.checkpoint_every_steps=2", "log.checkpoint_min_seconds=0", "log.tensorboard=false"]
    return [
        "train",
        "--dataset",
        str(dataset),
        "--out",
        str(out),
        *extra,
        *(a for s in sets for a in ("--set", s)),
    ]


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from helpers import write_synthetic

    return write_synthetic(tmp_path_factory.mktemp("demos") / "demos.hdf5", lengths=(60, 50, 70))


def test_a_full_disk_during_a_checkpoint_keeps_the_last_one_and_leaves_no_partial_one(
    tmp_path, demos, capsys
):
    from moedp.training.checkpoint import find_checkpoint, is_complete

    moedp(train_argv(demos, tmp_path / "measure", "--max-train-steps", "2"))  # one checkpoint's size, on disk
    one = sum(
        p.stat().st_size for p in (tmp_path / "measure" / "checkpoints" / "latest").rglob("*") if p.is_file()
    )
    with small_file_system(tmp_path / "disk", int(1.5 * one) + 2**20) as disk:  # room for one checkpoint only
        run = disk / "run"
        latest = run / "checkpoints" / "latest"
        assert said(train_argv(demos, run, "--max-train-steps", "6"), capsys) == (
            1,
            f"{latest}: could not write the checkpoint (No space "
            "left on device); the partial one was removed, "
            "latest (step 2) is kept",
        )
        assert not list(run.rglob("*.tmp")) and sorted(p.name for p in (run / "checkpoints").iterdir()) == [
            "latest"
        ]
        assert is_complete(latest) and find_checkpoint(run / "checkpoints") == latest
        assert json.loads((latest / "train_state.json").read_text())["step"] == 2


def test_a_read_only_output_folder_is_one_line_before_any_work(tmp_path, demos, capsys):
    from moedp.training.trainer import Trainer

    from test_train import tiny_config

    (tmp_path / "out").mkdir()
    Trainer(tiny_config(demos), tmp_path / "out" / "run").fit(until_step=2)
    with read_only(tmp_path / "out") as folder:
        reason = (
            "is on a read-only file system" if os.geteuid() == 0 else "is not writable (permission denied)"
        )
        before = tree(folder)
        assert said(train_argv(demos, folder / "new_run", "--max-train-steps", "2"), capsys) == (
            1,
            f"--out {folder / 'new_run'}: cannot be written: {folder} {reason}",
        )
        status, message = said(["train", "--resume", str(folder / "run")], capsys)
        assert status == 1 and message.endswith(
            f"{folder / 'run'}: cannot be written: {folder / 'run'} {reason}"
        )
        started = time.perf_counter()
        assert said(
            [
                "collect",
                "--task",
                TASK,
                "--episodes",
                "1",
                "--workers",
                "1",
                "--out",
                str(folder / "demos.hdf5"),
            ],
            capsys,
        ) == (1, f"--out {folder / 'demos.hdf5'}: cannot be written: {folder} {reason}")
        assert time.perf_counter() - started < 5  # before any episode
        assert tree(folder) == before


@pytest.fixture(scope="module")
def lerobot_folder(tmp_path_factory):
    from test_lerobot import write_lerobot_v3

    return write_lerobot_v3(tmp_path_factory.mktemp("lerobot") / "so100")


@pytest.mark.parametrize(
    "relative",
    ["data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"],
)
def test_a_truncated_parquet_file_is_one_line_in_inspect_and_train(
    relative, lerobot_folder, tmp_path, capsys
):
    folder = tmp_path / "so100"
    shutil.copytree(lerobot_folder, folder)
    damaged = folder / relative
    damaged.write_bytes(damaged.read_bytes()[: damaged.stat().st_size // 2])
    expected = f"{damaged}: not a readable parquet file, truncated or corrupted? (no parquet footer)"
    assert said(["inspect", str(folder)], capsys) == (1, expected)
    sets = [
        'policy.encoder.lowdim={"state": -1}',
        "policy.action_dim=3",
        "optim.batch_size=4",
        "policy.unet.down_dims=[8,16]",
        "policy.unet.step_embed_dim=8",
        "eval.every_epochs=0",
    ]
    assert said(
        [
            "train",
            "--dataset",
            str(folder),
            "--policy",
            "dp",
            "--out",
            str(tmp_path / "run"),
            *(a for s in sets for a in ("--set", s)),
        ],
        capsys,
    ) == (1, expected)
    assert not (tmp_path / "run").exists()


DEEP_OBJECT = '{"a":' * 100_000 + "1" + "}" * 100_000


def _policy_edits():
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    def metadata(change):
        def edit(policy):
            weights = policy / "model.safetensors"
            with safe_open(str(weights), "pt") as f:
                meta = dict(f.metadata())
            tensors = load_file(str(weights))
            change(meta)
            save_file(tensors, str(weights), metadata=meta)

        return edit

    def without_horizon(policy):  # from both config files: a default horizon would be used silently
        config = json.loads((policy / "config.json").read_text())
        del config["horizon"]
        (policy / "config.json").write_text(json.dumps(config))
        metadata(lambda m: m.update(config=json.dumps(config, indent=2)))(policy)

    return {
        "config.json nested 100k deep": (
            lambda p: (p / "config.json").write_text(DEEP_OBJECT),
            "config.json: JSON nested too deeply to be a moedp file",
        ),
        "config.json a list": (
            lambda p: (p / "config.json").write_text("[1]"),
            "config.json: expected a JSON object (a policy config), got list",
        ),
        "weights metadata without config": (
            metadata(lambda m: m.pop("config")),
            "model.safetensors: its metadata holds no 'config'",
        ),
        "weights metadata config not JSON": (
            metadata(lambda m: m.update(config="{not json")),
            "model.safetensors: metadata 'config': not valid JSON",
        ),
        "horizon missing from both": (without_horizon, "config.json: no 'horizon'; a policy config gives"),
    }


@pytest.mark.parametrize(
    "case",
    [
        "config.json nested 100k deep",
        "config.json a list",
        "weights metadata without config",
        "weights metadata config not JSON",
        "horizon missing from both",
    ],
)
def test_a_malformed_policy_checkpoint_is_one_line_in_eval_naming_the_file(case, tmp_path, capsys):
    from test_serve import tiny_policy

    run = tmp_path / "run"
    policy = run / "checkpoints" / "best" / "policy"
    tiny_policy().save_pretrained(policy)
    (run / "config.json").write_text(json.dumps({"task": TASK, "eval": {"conditions": "nominal"}}))
    edit, message = _policy_edits()[case]
    edit(policy)
    status, line = said(["eval", "--run", str(run), "--episodes", "1", "--workers", "1"], capsys)
    assert status == 1 and line.startswith(f"{policy}/") and message in line, line
    assert not (run / "eval").exists()
