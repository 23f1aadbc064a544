"""The CLI answers `--help` without importing the heavy libraries (torch, diffusers, robosuite, ray,
mujoco, h5py, matplotlib): checked in a fresh interpreter, since this test process has them loaded."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from moedp.cli import COMMANDS

HEAVY = ("torch", "diffusers", "robosuite", "mujoco", "h5py", "matplotlib", "ray")
SRC = str(Path(__file__).resolve().parents[1] / "src")


def python(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)


def loaded_heavy(code: str) -> list[str]:
    result = python(
        code + f"\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.splitlines()[-1])


def test_cli_and_every_command_module_import_no_heavy_library():
    modules = [module for module, _ in COMMANDS.values()]
    assert loaded_heavy(f"import moedp.cli\nfor m in {modules!r}: __import__(m)") == []


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_of_every_command_imports_no_heavy_library(command):
    argv = ["--help"] if command is None else [command, "--help"]
    code = f"""
import contextlib, io
from moedp.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        main({argv!r})
    except SystemExit as e:
        assert e.code == 0, e.code
assert ({command!r} or "COMMAND") in out.getvalue(), out.getvalue()
"""
    assert loaded_heavy(code) == []


def test_policy_package_still_exports_its_names_on_first_use():
    assert loaded_heavy("from moedp.policy import PolicyConfig") == []
    code = "from moedp.policy import DiffusionPolicy, EMA, RouterOverride\nprint(DiffusionPolicy.__name__)"
    assert "torch" in loaded_heavy(code)


def test_a_command_still_runs_through_the_cli():
    result = python("from moedp.cli import main\nmain(['tasks', 'pick_two_cubes'])")
    assert result.returncode == 0, result.stderr
    assert "pick_two_cubes" in result.stdout and "pick_green_cube" in result.stdout
