"""`moedp compare A B`: two sets of runs side by side, seed for seed (moedp.report.paired).

    moedp compare results/cpu_lowdim runs/bf16 --labels fp32 bf16 [--out FILE.md]

A and B are run folders or folders holding them; runs pair by (task, method, seed), MoE-DP runs
also by their auxiliary-loss variant.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("a", type=Path, help="run folders, or a folder holding them (the reference)")
    parser.add_argument("b", type=Path, help="the runs to set beside them")
    parser.add_argument(
        "--labels",
        nargs=2,
        default=["A", "B"],
        metavar=("LABEL_A", "LABEL_B"),
        help="column labels of the two sides (default A B)",
    )
    parser.add_argument("--out", type=Path, help="also write the markdown to this file")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace --out if it exists (default: refuse)"
    )


def run(args: argparse.Namespace) -> int:
    from moedp.commands import UsageError
    from moedp.commands.checks import check_out

    for path in (args.a, args.b):
        if not path.exists():
            raise UsageError(f"{path}: no such file or folder")
    if args.out is not None:
        check_out(args.out, args.overwrite, "--out")
    from moedp.report.paired import paired_markdown
    from moedp.report.runs import ReportError, find

    try:
        a, _ = find([args.a])
        b, _ = find([args.b])
    except ReportError as err:
        raise UsageError(str(err)) from None
    text = "\n".join(paired_markdown(a, b, tuple(args.labels))) + "\n"
    print(text, end="")
    if args.out is not None:
        from moedp.atomic import atomic_path

        with atomic_path(args.out) as tmp:
            tmp.write_text(text)
        print(f"wrote {args.out}")
    return 0
