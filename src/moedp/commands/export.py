"""`moedp export`: finished runs' small files and float16 weights, for committing (moedp.report.export).

    moedp export --root runs/cpu_lowdim --to results/cpu_lowdim

Every run folder below --root is copied to the same place below --to (config, summary, metrics,
evaluations, control, analysis, and RUN/checkpoints/latest/policy in float16, or with
--weight-seeds only for those seeds' runs); runs still
training or not yet evaluated are skipped and said so. `moedp report` then reads --to.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--root",
        type=Path,
        default=Path("runs/cpu_lowdim"),
        help="folder holding the run folders (default: runs/cpu_lowdim)",
    )
    parser.add_argument(
        "--to",
        type=Path,
        default=Path("results/cpu_lowdim"),
        help="where the exported runs go, same layout; files there are replaced "
        "(default: results/cpu_lowdim)",
    )
    parser.add_argument(
        "--weight-seeds",
        type=int,
        nargs="*",
        metavar="SEED",
        help="keep the float16 weights of these seeds' runs only; with no SEED, of none "
        "(default: every run's)",
    )


def run(args: argparse.Namespace) -> int:
    from moedp.commands import UsageError

    if not args.root.is_dir():
        raise UsageError(f"--root {args.root}: no such folder")
    if args.to.resolve() == args.root.resolve() or args.root.resolve() in args.to.resolve().parents:
        raise UsageError(f"--to {args.to}: inside --root {args.root}; export to another folder")
    from moedp.report.export import export_runs

    print(export_runs(args.root, args.to, weight_seeds=args.weight_seeds).summary)
    return 0
