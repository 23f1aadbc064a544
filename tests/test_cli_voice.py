"""One CLI voice (issue 44, item 4): every command answers a wrong option value with exit status 2 and
one line `moedp COMMAND: error: ...` in under a second of CPU time, before anything loads, writing
nothing; suggestions for typos; --print-config; help on every option; plain progress lines off a
terminal. Real subprocesses of `python -m moedp` in an empty working folder."""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from moedp.cli import COMMANDS, build_parser

SRC = Path(__file__).resolve().parents[1] / "src"
ONE_SECOND = 1.0  # the bound: the checks come before torch, robosuite or a dataset load


def moedp(args: list[str], cwd: Path, env: dict | None = None) -> tuple[subprocess.CompletedProcess, float]:
    environment = {
        **os.environ,
        "PYTHONPATH": str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        **(env or {}),
    }
    # the child's CPU time, not wall time: what the command costs, whatever else the machine runs
    # (CI runs a test file per core beside training runs); importing torch alone takes ~2 s of CPU
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(
        [sys.executable, "-m", "moedp", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        env=environment,
        timeout=120,
    )
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return proc, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def tree(folder: Path) -> dict[str, float]:
    return {str(p.relative_to(folder)): p.stat().st_mtime for p in folder.rglob("*")}


def fake_run(folder: Path, weights: bool = True, method: str = "moe_dp", task: str = "table_cleanup") -> Path:
    """A run folder as `moedp train` lays it out; the weights are placeholders (nothing loads them here)."""
    config = {
        "task": task,
        "method": method,
        "seed": 0,
        "policy": {"moe": {"num_experts": 4} if method != "dp" else None},
        "eval": {"conditions": "both", "episodes": 2},
    }
    (folder / "checkpoints" / "latest").mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(config))
    if weights:
        policy = folder / "checkpoints" / "latest" / "policy"
        policy.mkdir()
        (policy / "config.json").write_text("{}")
        (policy / "model.safetensors").write_bytes(b"")
    return folder


@pytest.fixture
def work(tmp_path) -> Path:
    """An empty working folder, with runs and inputs beside it (outside) so 'nothing written' is exact."""
    (tmp_path / "cwd").mkdir()
    fake_run(tmp_path / "run")
    fake_run(tmp_path / "dp_run", method="dp")
    fake_run(tmp_path / "no_weights", weights=False)
    return tmp_path


# each command with a wrong option value: (argv, words the one line must hold)
WRONG = {
    "demo": (["demo", "--condition", "disturbed:banana"], "disturbed:banana"),
    "selfcheck": (["selfcheck", "--max-train-steps", "0"], "--max-train-steps: must be > 0"),
    "collect": (["collect", "--task", "table_cleanup", "--episodes", "0", "--out", "d.hdf5"], "--episodes"),
    "merge": (["merge", "{w}/a.hdf5", "{w}/b.hdf5", "--out", "c.hdf5"], "a.hdf5: no such file"),
    "replay": (["replay", "{w}/missing.hdf5"], "missing.hdf5: no such file"),
    "train": (
        ["train", "--task", "table_cleanup", "--out", "r", "--set", "optim.lrr=1"],
        "did you mean optim.lr",
    ),
    "eval": (["eval", "--run", "{w}/run", "--condition", "disturbed:banana"], "table_cleanup"),
    "control": (["control", "--run", "{w}/run", "--controller", "oracle", "--order", "1,1"], "--order"),
    "analyze": (
        ["analyze", "--run", "{w}/run", "--share-threshold", "2"],
        "--share-threshold: must be in [0, 1]",
    ),
    "sweep": (["sweep", "--tasks", "table_cleanup", "--retries", "-1"], "--retries: must be >= 0"),
    "report": (["report", "{w}/no_runs", "--out", "r.md"], "no_runs: no such file or folder"),
    "compare": (["compare", "{w}/run", "{w}/no_runs"], "no_runs: no such file or folder"),
    "export": (["export", "--root", "{w}/no_runs", "--to", "results"], "no_runs: no such folder"),
    "tasks": (["tasks", "--all"], "unrecognized arguments: --all"),
    "inspect": (["inspect", "{w}/run"], "is a run folder; moedp inspect reads demo files"),
    "serve": (["serve", "--run", "{w}/run", "--port", "70000"], "--port: must be in [0, 65535]"),
}


def test_every_command_has_a_wrong_value_case():
    assert sorted(WRONG) == sorted(COMMANDS)


@pytest.mark.parametrize("command", list(WRONG))
def test_a_wrong_option_value_is_exit_2_one_line_under_a_second_nothing_written(work, command):
    argv, words = WRONG[command]
    argv = [a.replace("{w}", str(work)) for a in argv]
    before = tree(work)
    proc, seconds = moedp(argv, work / "cwd")
    lines = (proc.stdout + proc.stderr).splitlines()
    assert proc.returncode == 2, (proc.returncode, lines)
    assert len(lines) == 1 and proc.stdout == "", lines
    assert lines[0].startswith(f"moedp {command}: error: ") and words in lines[0], lines[0]
    assert tree(work) == before
    assert seconds < ONE_SECOND, f"{seconds:.2f} s: {argv}"


@pytest.mark.parametrize(
    "argv, words",
    [
        (["eval", "--run", "{w}/missing_run"], "--run {w}/missing_run: no such folder"),
        (["eval", "--run", "{w}/runn"], "did you mean {w}/run "),
        (["eval", "--run", "{w}/no_weights"], "no checkpoints/best or latest/policy"),
        (
            ["eval", "--run", "{w}/run", "--checkpoint", "best"],
            "no checkpoints/best/policy; checkpoints in this run: latest",
        ),
        (["eval", "--run", "{w}/run", "--device", "gpu"], "--device gpu: not a torch device"),
        (
            ["control", "--run", "{w}/dp_run", "--controller", "oracle", "--order", "1,2,3,4,5,6"],
            "has no experts",
        ),
        (
            [
                "control",
                "--run",
                "{w}/run",
                "--controller",
                "oracle",
                "--order",
                "1,2,3,4,5,6",
                "--condition",
                "disturbed:banana",
            ],
            "disturbed:banana",
        ),
        (["analyze", "--run", "{w}/dp_run"], "has no router to analyse"),
        (["demo", "--checkpoint", "latest"], "this command has no --run"),
        (
            ["demo", "--checkpoint", "{w}/no_weights"],
            "--checkpoint {w}/no_weights: no checkpoints/best or latest",
        ),
        (["train"], "--out RUN_DIR is required"),
        (["train", "--lr", "1e-3"], "did you mean --set optim.lr=1e-3?"),
        (["train", "--polcy", "dp"], "did you mean --policy?"),
        (["train", "--task", "table_cleanup", "--out", "r"], "data/table_cleanup.hdf5 do not exist"),
        (["train", "--dataset", "{w}/nothing.hdf5", "--out", "r"], "no such file or folder"),
        (["trian"], "did you mean train?"),
        (["eval", "--run", "{w}/run", "--samplr", "ddim"], "did you mean --sampler?"),
        (["eval", "--run", "{w}/run", "--sampler", "ddin"], "did you mean ddim?"),
    ],
)
def test_usage_errors_say_what_was_meant(work, argv, words):
    argv = [a.replace("{w}", str(work)) for a in argv]
    before = tree(work)
    proc, seconds = moedp(argv, work / "cwd")
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and proc.stdout == "", (
        proc.returncode,
        proc.stdout,
        lines,
    )
    assert re.match(r"moedp( \w+)?: error: ", lines[0]) and words.replace("{w}", str(work)) in lines[0], (
        lines[0]
    )
    assert tree(work) == before
    assert seconds < ONE_SECOND, f"{seconds:.2f} s: {argv}"


def test_a_failure_is_exit_1_in_the_same_voice(work):
    (work / "garbage.hdf5").write_bytes(b"not an hdf5 file")
    proc, _ = moedp(["inspect", work / "garbage.hdf5"], work / "cwd")
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"moedp inspect: error: {work / 'garbage.hdf5'}: not an hdf5 file; "
        "expected a robomimic-layout hdf5 dataset"
    ]


def test_print_config_shows_every_set_key_and_writes_nothing(work):
    before = tree(work)
    proc, _ = moedp(
        [
            "train",
            "--task",
            "table_cleanup",
            "--print-config",
            "--set",
            "optim.lr=5e-4",
            "--set",
            "policy.moe.top_k=1",
        ],
        work / "cwd",
    )
    assert proc.returncode == 0, proc.stderr
    config = json.loads(proc.stdout)
    assert config["optim"]["lr"] == 5e-4 and config["policy"]["moe"]["top_k"] == 1
    assert config["task"] == "table_cleanup" and {"data", "optim", "eval", "log"} <= set(config)
    assert tree(work) == before
    resumed, _ = moedp(["train", "--resume", work / "run", "--print-config"], work / "cwd")
    assert (
        resumed.returncode == 1 and "moedp train: error: --resume: " in resumed.stderr
    )  # a fake run's config


def test_every_option_of_every_command_has_help():
    parser = build_parser()
    missing = []
    for name, sub in parser._subparsers._group_actions[0].choices.items():
        for action in sub._actions:
            if action.help is None or (action.help != argparse.SUPPRESS and not action.help.strip()):
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
    assert missing == []


def test_checkpoint_has_one_meaning_and_one_help_text():
    parser = build_parser()
    helps = {}
    for name, sub in parser._subparsers._group_actions[0].choices.items():
        for action in sub._actions:
            if "--checkpoint" in action.option_strings:
                helps[name] = action.help
    from moedp.commands import CHECKPOINT_HELP

    assert sorted(helps) == ["analyze", "control", "demo", "eval", "serve"]
    assert all(CHECKPOINT_HELP in text for text in helps.values()), helps


def test_the_task_index_is_the_registry():
    from moedp import sim
    from moedp.commands.task_index import TASKS, index_entry, task_facts

    stale = [
        index_entry(name)
        for name in sim.TASK_NAMES
        if name not in TASKS
        or task_facts(name)
        != (tuple(sim.get_task(name).subtask_names), tuple(sim.get_task(name).disturbance_objects))
    ]
    assert stale == [], "update moedp/commands/task_index.py TASKS with:\n" + "\n".join(stale)
    assert sorted(TASKS) == sorted(sim.TASK_NAMES)


def test_the_light_copies_of_library_constants_agree():
    from moedp.commands.demo import BUNDLED_TASK

    assert re.search(
        rf'^BUNDLED_TASK = "{BUNDLED_TASK}"', (SRC / "moedp" / "apps" / "demo.py").read_text(), re.M
    )


PROGRESS = """
import time
from moedp.progress import progress_bar, progress_write
bar = progress_bar(total=5, desc="train", unit="step")
for step in range(5):
    time.sleep(0.01)
    bar.update(1)
    bar.set_postfix(loss=f"{1 / (step + 1):.3f}", refresh=False)
progress_write("a note")
bar.close()
"""


def test_progress_is_plain_lines_off_a_terminal(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(SRC), "MOEDP_PROGRESS_SECONDS": "0"}
    proc = subprocess.run(
        [sys.executable, "-c", PROGRESS], capture_output=True, text=True, env=env, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert "\r" not in proc.stderr and "a note" in lines
    steps = [line for line in lines if line.startswith("train: ")]
    assert [line.split(" ")[1] for line in steps] == ["1/5", "2/5", "3/5", "4/5", "5/5"]
    assert steps[-1].startswith("train: 5/5 step (100%), ") and steps[-1].endswith("loss=0.200")
    assert "left" in steps[0]
    quiet = subprocess.run(
        [sys.executable, "-c", PROGRESS],
        capture_output=True,
        text=True,
        timeout=60,
        env={**env, "MOEDP_PROGRESS_SECONDS": "3600"},
    )
    assert [line for line in quiet.stderr.splitlines() if line.startswith("train: ")] == [
        quiet.stderr.splitlines()[-1]
    ]  # only the final line when the interval is long
