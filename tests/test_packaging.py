"""Who installs what: the robot side gets the client without the simulator or torch, and the
README's `make demo` / `make test` still install everything."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
SIM_AND_TRAINING = (
    "torch",
    "diffusers",
    "robosuite",
    "mujoco",
    "h5py",
    "accelerate",
    "matplotlib",
    "pyarrow",
    "av",
)


def names(requirements: list[str]) -> set[str]:
    return {re.split(r"[\[<>=!~; ]", r, maxsplit=1)[0].lower() for r in requirements}


def test_the_client_imports_without_the_simulator_or_torch():
    code = (
        "import sys, json\nfrom moedp.serve.client import PolicyClient\n"
        f"print(json.dumps([m for m in {SIM_AND_TRAINING!r} if m in sys.modules]))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == []


def test_a_plain_install_is_the_client_and_the_extras_add_the_rest():
    base = names(PROJECT["dependencies"])
    assert base == {"numpy", "msgpack", "websockets"}
    extras = PROJECT["optional-dependencies"]
    assert {"robosuite", "mujoco"} <= names(extras["sim"]) and "torch" in names(extras["policy"])
    assert {"pyarrow", "av"} == names(extras["lerobot"])
    everything = set().union(*(names(r) for k, r in extras.items() if k not in ("all", "dev", "wandb")))
    everything -= {"moedp"}
    included = extras["all"][0]  # "moedp[policy,sim,...]"
    assert names(extras["all"]) == {"moedp"}
    covered = set().union(*(names(extras[e]) for e in re.search(r"\[(.*)\]", included).group(1).split(",")))
    assert everything <= covered


def test_make_installs_every_extra():
    install = [
        line
        for line in (ROOT / "Makefile").read_text().splitlines()
        if "pip install" in line and "-e" in line
    ]
    assert install and all("all" in line and "dev" in line for line in install), install
