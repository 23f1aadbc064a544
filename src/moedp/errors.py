"""The errors moedp's library raises: one base, `MoedpError`, and one subclass per concern.

Every message is one line naming the file, key or option and what was expected, so a caller
(the `moedp` commands, a notebook, a Ray job) can show it as it is:

    try:
        train(resolve_config("cpu_lowdim", "table_cleanup", "moe_dp"), "runs/tc_moe")
    except MoedpError as err:
        print(err)

The commands turn them into `moedp COMMAND: error: MESSAGE` and an exit status (1; 2 where the
command line itself asks for the impossible). Each module's own error class (DatasetError,
EvalError, SweepError, ...) subclasses one of these, so `except MoedpError` catches them all.
The classes also subclass ValueError (or RuntimeError), as they did before the base existed.
Pure Python: the robot client imports it without torch.
"""

from __future__ import annotations


class MoedpError(Exception):
    """Base of every error moedp's library raises on purpose."""


class ConfigError(MoedpError, ValueError):
    """A configuration that cannot be used: a preset, method, `--set` key or value, a config.json."""


class DataError(MoedpError, ValueError):
    """Demonstrations that cannot be read or trained on: a missing file, a wrong layout, NaN."""


class CheckpointError(MoedpError, ValueError):
    """Weights that cannot be written or loaded: missing, corrupted, or of another configuration."""


class RunFolderError(MoedpError, ValueError):
    """A run folder (or a file in it) that is not what a command expects."""


__all__ = ["CheckpointError", "ConfigError", "DataError", "MoedpError", "RunFolderError"]
