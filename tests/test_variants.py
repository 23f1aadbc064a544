"""A new policy variant is one registry entry (moedp.policy.variants.VARIANTS): a toy one, DP with
a narrow dense MLP, added in one file, is trained through the Python API (resolve_config +
train), swept by `moedp sweep` and shown as a column of `moedp report`'s tables.

The file is a `sitecustomize.py` on PYTHONPATH, so that every process of the sweep (Ray's trial
workers too) has the entry, as a variant written into variants.py would be everywhere."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import write_synthetic

SRC = str(Path(__file__).resolve().parents[1] / "src")
NAME, LABEL = "dp_mlp_narrow", "DP-MLP-narrow"
TOY_VARIANT = f'''
from moedp.policy.config import DenseMlpConfig
from moedp.policy.variants import VARIANTS, Variant

VARIANTS["{NAME}"] = Variant("{NAME}", "{LABEL}", "dense", help="DP with a dense MLP as wide as its input",
                             settings=lambda moe: DenseMlpConfig(hidden_factor=1, activation=moe.activation))
'''
TINY = [
    "optim.batch_size=16",
    "optim.warmup_steps=1",
    "optim.max_steps=4",
    "log.every_steps=1",
    "threads=1",
    "data.filter_key=null",
    "log.tensorboard=false",
]


@pytest.fixture
def toy_variant(tmp_path):
    """The variant's one file, and its entry in this process's registry (removed afterwards)."""
    from moedp.policy.variants import VARIANTS

    folder = tmp_path / "toy_variant"
    folder.mkdir()
    (folder / "sitecustomize.py").write_text(TOY_VARIANT)
    exec(compile(TOY_VARIANT, str(folder / "sitecustomize.py"), "exec"), {})
    yield folder
    VARIANTS.pop(NAME, None)


def test_a_registered_variant_trains_through_the_python_api(tmp_path, toy_variant):
    from moedp.errors import ConfigError, MoedpError, RunFolderError
    from moedp.policy import DiffusionPolicy
    from moedp.training import resolve_config, train

    dataset = write_synthetic(tmp_path / "demos.hdf5", lengths=(40, 30))
    config = resolve_config("cpu_lowdim", None, NAME, [*TINY, f"data.dataset={dataset}"])
    assert config.method == NAME and config.policy.moe is None and config.policy.dense.hidden_factor == 1
    run = tmp_path / "run"
    summary = train(config, run)
    assert summary["step"] == 4
    written = json.loads((run / "config.json").read_text())
    assert written["method"] == NAME and written["policy"]["moe"] is None
    assert written["policy"]["dense"] == {"hidden_factor": 1, "activation": "silu"}  # the preset's activation
    policy = DiffusionPolicy.from_pretrained(run / "checkpoints" / "latest" / "policy")
    width = policy.config.encoder.feature_dim
    assert policy.moe is None and [
        m.out_features for m in policy.dense.modules() if hasattr(m, "out_features")
    ] == [width, width]  # d -> 1 x d -> d
    with pytest.raises(RunFolderError, match="already holds a run; continue it with resume=True"):
        train(config, run)  # nothing overwritten unasked
    with pytest.raises(ConfigError, match=f"method must be one of .*'{NAME}'.*, got 'lstm'"):
        resolve_config("cpu_lowdim", None, "lstm")
    with pytest.raises(MoedpError, match="policy.dense.hidden: unknown key"):
        resolve_config("cpu_lowdim", None, NAME, ["policy.dense.hidden=3"])


def test_a_registered_variant_is_swept_and_reported(tmp_path, toy_variant):
    from test_sweep import TOY, results, sweep

    env = {"PYTHONPATH": os.pathsep.join([str(toy_variant), SRC])}
    helped = subprocess.run(
        [sys.executable, "-m", "moedp", "train", "--help"],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
        timeout=120,
    )
    assert f"{NAME}: DP with a dense MLP as wide as its input" in " ".join(helped.stdout.split())
    proc = sweep(tmp_path, "--tasks", "table_cleanup", "--methods", NAME, *TOY, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    [row] = results(tmp_path)
    run = tmp_path / "runs" / "table_cleanup" / NAME / "seed0"
    assert row["status"] == "done" and row["method"] == NAME and row["run"] == str(run)
    config = json.loads((run / "config.json").read_text())
    assert config["method"] == NAME and config["policy"]["dense"]["hidden_factor"] == 1
    assert (run / "eval" / "final" / "eval.json").is_file()

    page_path = tmp_path / "results.md"
    report = subprocess.run(
        [sys.executable, "-m", "moedp", "report", str(tmp_path / "runs"), "--out", str(page_path)],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
        timeout=300,
    )
    assert report.returncode == 0, report.stderr
    page = page_path.read_text()
    assert f"| task | condition | {LABEL} | paper DP | paper MoE-DP |" in page  # Table I's column
    assert f"| recipe | task | {LABEL} |" in page  # its parameter counts
    # the runs table: 3 of the recipe's 6 steps (--max-train-steps); the precision is what `auto` chose
    assert re.search(rf"\| cpu_lowdim \((fp32|bf16), 6 steps\) \| table_cleanup \| {NAME} \| 0 \| 3 \|", page)
