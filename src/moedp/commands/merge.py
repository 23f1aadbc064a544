"""`moedp merge A.hdf5 B.hdf5 ... --out C.hdf5`: one demo file from several (moedp.data.hdf5)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "inputs", nargs="+", type=Path, help="demo files of one task and environment, in order"
    )
    parser.add_argument("--out", type=Path, required=True, help="the merged hdf5 file to write")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace --out if it exists (default: refuse)"
    )


def run(args: argparse.Namespace) -> int:
    from moedp.commands import CommandError, UsageError
    from moedp.commands.checks import check_out

    if len(args.inputs) < 2:
        raise UsageError(f"give two or more dataset files to merge, got {len(args.inputs)}")
    if args.out.resolve() in {p.resolve() for p in args.inputs}:
        raise UsageError(f"--out {args.out} is one of the inputs; write the merge to a new file")
    for path in args.inputs:
        if not path.is_file():
            raise UsageError(f"{path}: no such file; expected an hdf5 demo file")
    check_out(args.out, args.overwrite, "--out")

    from moedp.data.hdf5 import DatasetError, merge_datasets

    try:
        demos = merge_datasets(args.inputs, args.out)
    except (DatasetError, FileNotFoundError) as err:
        raise CommandError(str(err)) from None
    print(f"wrote {demos} demos from {len(args.inputs)} files to {args.out}")
    return 0
