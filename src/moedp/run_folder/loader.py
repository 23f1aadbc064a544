"""Loading the MoE-DP policy of a run folder, for analysis and control (the folder: moedp.run_folder)."""

from __future__ import annotations

import os

from moedp.policy import DiffusionPolicy
from moedp.run_folder import RunFolder, RunFolderError, is_moe_run


def load_run_policy(run_dir: str | os.PathLike, checkpoint: str | None = None, device: str = "cpu"):
    """(policy, checkpoint name) by the run folder's checkpoint rule; refuses a DP run (it has no
    router to analyse)."""
    run = RunFolder(run_dir)
    run_config = run.read_config()
    if not is_moe_run(run_config):
        raise RunFolderError(
            f"--run {run_dir}: this is a DP run (method {run_config.get('method')!r}, no MoE layer); "
            f"skill analysis needs an MoE-DP run"
        )
    name, path = run.resolve_checkpoint(checkpoint)
    policy = DiffusionPolicy.from_pretrained(path, map_location=device)
    if policy.moe is None:
        raise RunFolderError(
            f"{path}: the checkpoint has no MoE layer (config moe is null); skill analysis needs MoE-DP"
        )
    return policy, name
