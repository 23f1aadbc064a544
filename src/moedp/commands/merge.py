"""`moedp merge A.hdf5 B.hdf5 ... --out C.hdf5`: one demo file from several (moedp.data.hdf5)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", type=Path, help="demo files of one task and environment, in order")
    parser.add_argument("--out", type=Path, required=True, help="the merged hdf5 file to write")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists (default: refuse)")


def run(args: argparse.Namespace) -> int:
    from moedp.atomic import refuse_existing
    from moedp.data.hdf5 import DatasetError, merge_datasets

    try:
        if args.out.resolve() in {p.resolve() for p in args.inputs}:
            raise DatasetError(f"--out {args.out} is one of the inputs; write the merge to a new file")
        refuse_existing(args.out, args.overwrite, DatasetError)
        demos = merge_datasets(args.inputs, args.out)
    except (DatasetError, FileNotFoundError) as err:
        raise SystemExit(f"moedp merge: {err}") from None
    print(f"wrote {demos} demos from {len(args.inputs)} files to {args.out}")
    return 0
