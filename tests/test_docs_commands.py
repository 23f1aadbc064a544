"""Every command in the ```bash blocks of README.md and docs/robot.md, run as written through a
shell at toy size: numbers of episodes / workers shrunk, a few size options appended, nothing
else changed. A command edited in the docs is the command tested.

The files the docs name are made the way other tools make them: `moedp collect` for
data/table_cleanup.hdf5, MimicGen's layout for stack_three_d0.hdf5 and stack_d0.hdf5, a LeRobot
v3 folder with AV1 video for ~/data/so100_pick (HOME points into the workspace).

Not run: `make demo` / `make test` (the bundled demo and this suite; their own tests cover them),
`moedp serve --host 0.0.0.0` (tests bind to loopback only) and the cluster form of `moedp sweep`
(`ray start`, `RAY_ADDRESS=...`: tests/test_sweep.py runs it against a `ray start --head` of its
own); `moedp serve` runs in the background and answers one request.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from external_formats import MIMICGEN_SIGNALS, write_mimicgen_hdf5

ROOT = Path(__file__).resolve().parents[1]
SKIPPED = (r"^make ", r"--host 0\.0\.0\.0", r"^ray start ", r"^RAY_ADDRESS=")
# appended to every `moedp train` that starts a run: a few optimiser steps of small networks
TOY_TRAIN = [
    "optim.max_steps=6",
    "optim.batch_size=8",
    "optim.warmup_steps=1",
    "log.every_steps=1",
    "policy.mlp.hidden_dim=32",
    "policy.mlp.num_blocks=1",
    "policy.unet.down_dims=[8,16]",
    "policy.unet.step_embed_dim=8",
    "policy.encoder.backbone_width=0.125",
    "policy.encoder.num_keypoints=4",
    "policy.encoder.camera_feature_dim=8",
    "data.num_workers=0",
]
TOY_STEPS = "8"  # env steps per evaluation / control / video episode


def bash_commands(path: Path) -> list[str]:
    """The commands of the file's ```bash blocks: continuation lines joined, comments dropped."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", path.read_text(), re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"\s+#\s.*$", "", line).strip()
            if line and not line.startswith("#"):
                commands.append(re.sub(r"\s+", " ", line))
    return commands


def toy(command: str) -> str:
    command = re.sub(r"--episodes \d+", "--episodes 1", command)
    command = re.sub(r"--workers \d+", "--workers 1", command)
    if command.startswith("moedp train") and "--resume" not in command:
        command += " --max-train-steps 3" + "".join(
            f" --set '{s}'" for s in TOY_TRAIN
        )  # the resume goes on to 6
    elif command.startswith("moedp sweep"):  # 1 demo per task, two trials at a time
        command += (
            " --demos 1 --max-train-steps 3 --condition nominal --num-cpus 2 --max-episode-steps "
            + TOY_STEPS
            + "".join(f" --set '{s}'" for s in TOY_TRAIN)
        )
    elif command.startswith("moedp replay"):
        command += " --size 32"
    elif command.startswith(("moedp eval", "moedp control")):
        command += f" --max-episode-steps {TOY_STEPS}"
    elif command.startswith("moedp analyze") and "--video" in command:
        command += f" --max-episode-steps {TOY_STEPS} --workers 1"
    return command


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    from test_lerobot import write_lerobot_v3

    root = tmp_path_factory.mktemp("docs")
    (root / "bin").mkdir()
    launcher = root / "bin" / "moedp"
    launcher.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m moedp "$@"\n')
    launcher.chmod(0o755)
    write_mimicgen_hdf5(root / "stack_three_d0.hdf5")
    write_mimicgen_hdf5(root / "stack_d0.hdf5", images=True)
    (root / "home" / "data").mkdir(parents=True)
    write_lerobot_v3(root / "home" / "data" / "so100_pick")
    env = {
        **os.environ,
        "PATH": f"{root / 'bin'}{os.pathsep}{os.environ['PATH']}",
        "HOME": str(root / "home"),
        "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
        "OMP_NUM_THREADS": "1",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
    }
    return root, env


def run_doc(path: Path, workspace) -> dict[str, str]:
    root, env = workspace
    outputs = {}
    for command in bash_commands(path):
        if any(re.search(p, command) for p in SKIPPED):
            continue
        if command.startswith("moedp serve"):
            outputs[command] = serve_once(toy(command), root, env)
            continue
        proc = subprocess.run(
            ["bash", "-c", toy(command)], cwd=root, env=env, capture_output=True, text=True, timeout=300
        )
        assert proc.returncode == 0, (
            f"{path.name}: `{toy(command)}` exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
        )
        outputs[command] = proc.stdout
    return outputs


def serve_once(command: str, root: Path, env: dict) -> str:
    from moedp.serve.client import PolicyClient

    process = subprocess.Popen(
        ["bash", "-c", f"exec {command} --port 0"],
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        lines = []
        for line in process.stdout:
            lines.append(line)
            if line.startswith("listening on "):
                break
        assert lines and lines[-1].startswith("listening on "), "".join(lines)
        with PolicyClient(lines[-1].split()[2].rstrip(";")) as client:
            info = client.info()
        return json.dumps(info, default=str)
    finally:
        process.terminate()
        process.wait(10)


@pytest.mark.slow
def test_readme_commands_run_as_written(workspace):
    root, _ = workspace
    outputs = run_doc(ROOT / "README.md", workspace)
    assert any(c.startswith("moedp report") for c in outputs) and (root / "results.md").is_file()
    assert (
        json.loads((root / "runs" / "tc_moe" / "summary.json").read_text())["step"] == 6
    )  # resumed to the end
    swept = sorted(
        p.relative_to(root / "runs" / "sweep")
        for p in (root / "runs" / "sweep").glob("*/*/seed*/eval/final/eval.json")
    )
    assert [str(p.parents[2]) for p in swept] == [
        f"{t}/{m}/seed{s}"
        for t in ("pick_two_cubes", "table_cleanup")
        for m in ("dp", "moe_dp")
        for s in (0, 1)
    ]
    assert (root / "sweep.md").is_file()
    stack = json.loads((root / "runs" / "stack" / "analysis" / "analysis.json").read_text())
    assert stack["subtask_names"] == [*MIMICGEN_SIGNALS, "final"] and stack["warnings"] == []


@pytest.mark.slow
def test_robot_md_commands_run_as_written(workspace):
    root, _ = workspace
    if not (root / "runs" / "tc_moe").is_dir():  # `moedp serve --run runs/tc_moe` serves the README's run
        run_doc(ROOT / "README.md", workspace)
    outputs = run_doc(ROOT / "docs" / "robot.md", workspace)
    assert any(c.startswith("moedp serve") for c in outputs)
    config = json.loads((root / "runs" / "so100" / "config.json").read_text())
    assert config["policy"]["action_dim"] == 3 and Path(config["data"]["dataset"]).is_absolute()
    with __import__("h5py").File(root / "runs" / "so100" / "dataset.hdf5", "r") as f:
        assert json.loads(f["data"].attrs["subtask_names"]) == ["subtask_0", "subtask_1", "subtask_2"]
