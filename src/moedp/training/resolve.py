"""The config a run trains with: a preset for (task, method), then KEY=VALUE lines of set files,
then KEY=VALUE overrides, each checked against its field's type. What `moedp train`, `moedp
sweep` (its cells and --auto-moe) and a notebook all call:

    from moedp.training import resolve_config, train
    config = resolve_config("cpu_lowdim", "table_cleanup", "moe_dp", ["optim.lr=3e-4"], ["best.set"])
    summary = train(config, "runs/tc_moe")

Errors are `moedp.errors.ConfigError` (a ValueError), one line naming the key, file or value.
No torch: the commands resolve (and refuse) a config before anything heavy loads.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from moedp.errors import ConfigError
from moedp.policy.variants import MOE_DP, get_variant
from moedp.training.config import INFER_FROM_DATA, TrainConfig, apply_overrides
from moedp.training.presets import make_preset

PathLike = str | os.PathLike


def read_set_file(path: PathLike) -> list[str]:
    """The KEY=VALUE lines of a set file (e.g. `moedp sweep --auto-moe`'s best.set); blank lines
    and '#' comments skipped. ConfigError naming the file when it cannot be read or a line is
    not KEY=VALUE."""
    try:
        with open(path) as file:
            lines = file.read().splitlines()
    except OSError as err:
        raise ConfigError(f"{path}: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file; expected KEY=VALUE lines") from None
    sets = [line.strip() for line in lines if line.strip() and not line.lstrip().startswith("#")]
    for line in sets:
        if "=" not in line:
            raise ConfigError(f"{path}: expected KEY=VALUE lines, got {line!r}")
    return sets


def resolve_config(
    preset: str = "cpu_lowdim",
    task: str | None = None,
    method: str = MOE_DP,
    overrides: Sequence[str] = (),
    set_files: Sequence[PathLike] = (),
    *,
    seed: int | None = None,
    num_demos: int | None = None,
) -> TrainConfig:
    """The TrainConfig of `preset` for (task, method), `seed` and `num_demos` when given, then the
    lines of `set_files` in order, then `overrides` ("policy.moe.top_k=1"). Sizes the data
    decides (policy.action_dim, low-dim keys at -1) stay at -1 unless overridden: `train` reads
    them from the dataset. Raises ConfigError (unknown preset or method, a bad key or value)."""
    get_variant(method)
    try:
        config = make_preset(preset, task, method)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if seed is not None:
        config.seed = seed
    if num_demos is not None:
        config.data.num_demos = num_demos
    assignments = [*(line for path in set_files for line in read_set_file(path)), *overrides]
    try:
        values = apply_overrides(config.to_dict(), assignments)
        if not any(a.partition("=")[0] == "policy.action_dim" for a in assignments):
            values["policy"]["action_dim"] = INFER_FROM_DATA  # read from the data by the Trainer
        return TrainConfig.from_dict(values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err)) from None
