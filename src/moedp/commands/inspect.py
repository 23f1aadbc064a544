"""`moedp inspect PATH`: summarise a demo file or a LeRobot v3 folder (moedp.data.inspect)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="hdf5 file, or a LeRobot v3 dataset folder (with meta/info.json)")


def run(args: argparse.Namespace) -> int:
    from moedp.data.hdf5 import DatasetError
    from moedp.data.inspect import inspect_hdf5, inspect_lerobot
    from moedp.data.lerobot import is_lerobot_folder

    try:
        lines = inspect_lerobot(args.path) if is_lerobot_folder(args.path) else inspect_hdf5(args.path)
    except (DatasetError, FileNotFoundError) as err:
        raise SystemExit(f"moedp inspect: {err}") from None
    print("\n".join(lines))
    return 0
