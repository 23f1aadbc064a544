"""`moedp inspect PATH`: summarise a demo file or a LeRobot v3 folder (moedp.data.inspect)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "path", type=Path, help="hdf5 demo file, or a LeRobot v3 dataset folder (with meta/info.json)"
    )


def run(args: argparse.Namespace) -> int:
    from moedp.commands import CommandError, UsageError

    if not args.path.exists():
        raise UsageError(
            f"{args.path}: no such file or folder; expected an hdf5 demo file or a LeRobot v3 folder"
        )
    if (args.path / "config.json").is_file() and not (args.path / "meta" / "info.json").is_file():
        if (args.path / "model.safetensors").is_file():
            raise UsageError(
                f"{args.path} is a policy folder (config.json + model.safetensors); moedp inspect reads "
                "demo files (hdf5) and LeRobot v3 folders"
            )
        raise UsageError(
            f"{args.path} is a run folder; moedp inspect reads demo files (hdf5) and LeRobot v3 "
            f"folders: the run's demos are data.dataset in {args.path / 'config.json'}, and "
            f"moedp analyze --run {args.path} reads the run"
        )
    from moedp.data.hdf5 import DatasetError
    from moedp.data.inspect import inspect_hdf5, inspect_lerobot
    from moedp.data.lerobot import is_lerobot_folder

    try:
        lines = inspect_lerobot(args.path) if is_lerobot_folder(args.path) else inspect_hdf5(args.path)
    except (DatasetError, FileNotFoundError) as err:
        raise CommandError(str(err)) from None
    print("\n".join(lines))
    return 0
