"""Loading the MoE-DP policy of a run folder for analysis (the folder itself: moedp.run_folder)."""

from __future__ import annotations

import os

from moedp.errors import MoedpError
from moedp.policy import DiffusionPolicy
from moedp.run_folder import RunFolder, is_moe_run


class AnalysisError(MoedpError, ValueError):
    """A run, option or file the analysis cannot use; the message names it and what was expected."""


def load_run_policy(run_dir: str | os.PathLike, checkpoint: str | None = None, device: str = "cpu"):
    """(policy, checkpoint name) by the run folder's checkpoint rule; refuses a DP run (it has no
    router to analyse)."""
    run = RunFolder(run_dir)
    run_config = run.read_config()
    if not is_moe_run(run_config):
        raise AnalysisError(f"--run {run_dir}: this is a DP run (method {run_config.get('method')!r}, no MoE layer); "
                            f"skill analysis needs an MoE-DP run")
    name, path = run.resolve_checkpoint(checkpoint)
    policy = DiffusionPolicy.from_pretrained(path, map_location=device)
    if policy.moe is None:
        raise AnalysisError(f"{path}: the checkpoint has no MoE layer (config moe is null); skill analysis needs MoE-DP")
    return policy, name
