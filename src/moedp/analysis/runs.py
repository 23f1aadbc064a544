"""Reading a run folder written by `moedp train`: its config and its EMA policy checkpoint."""

from __future__ import annotations

import json
import os
from pathlib import Path

CHECKPOINTS = ("best", "latest")


class AnalysisError(ValueError):
    """A run, option or file the analysis cannot use; the message names it and what was expected."""


def read_run_config(run_dir: str | os.PathLike) -> dict:
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise AnalysisError(f"--run {run_dir}: no config.json; expected a run folder written by `moedp train`")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise AnalysisError(f"{path}: not valid JSON ({err})") from None


def checkpoint_dir(run_dir: str | os.PathLike, checkpoint: str | None = None) -> tuple[str, Path]:
    """(name, RUN/checkpoints/<name>/policy). None: "best" when the run has one (it only exists
    once an evaluation ran), else "latest", said once on stdout. The one rule for eval, control,
    analyze, serve and demo."""
    run_dir = Path(run_dir)
    if checkpoint is not None and checkpoint not in CHECKPOINTS:
        raise AnalysisError(f"--checkpoint {checkpoint!r}: expected one of {', '.join(CHECKPOINTS)}")
    from moedp.training_checkpoint import policy_dir

    for name in ([checkpoint] if checkpoint else CHECKPOINTS):
        path = policy_dir(run_dir, name)  # <name>.old's after a kill mid-swap
        if path is not None:
            if checkpoint is None and name != CHECKPOINTS[0]:
                print(f"{run_dir}: no {CHECKPOINTS[0]} checkpoint (no evaluation during training); using {name}")
            return name, path
    found = sorted(p.name for p in (run_dir / "checkpoints").glob("*") if (p / "policy").is_dir())
    wanted = checkpoint or " or ".join(CHECKPOINTS)
    raise AnalysisError(f"--run {run_dir}: no checkpoints/{wanted}/policy; checkpoints in this run: "
                        f"{', '.join(found) or 'none'}")


def is_moe_run(run_config: dict) -> bool:
    return run_config.get("method", "moe_dp") != "dp" and (run_config.get("policy") or {}).get("moe") is not None


def load_run_policy(run_dir: str | os.PathLike, checkpoint: str | None = None, device: str = "cpu"):
    """(policy, checkpoint name); refuses a DP run (it has no router to analyse)."""
    from moedp.policy import DiffusionPolicy

    run_config = read_run_config(run_dir)
    if not is_moe_run(run_config):
        raise AnalysisError(f"--run {run_dir}: this is a DP run (method {run_config.get('method')!r}, no MoE layer); "
                            f"skill analysis needs an MoE-DP run")
    name, path = checkpoint_dir(run_dir, checkpoint)
    policy = DiffusionPolicy.from_pretrained(path, map_location=device)
    if policy.moe is None:
        raise AnalysisError(f"{path}: the checkpoint has no MoE layer (config moe is null); skill analysis needs MoE-DP")
    return policy, name
