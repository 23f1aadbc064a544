"""`moedp report RUNS...`: the paper's tables and figures from run folders (moedp.report)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", type=Path, help="run folders, or folders holding them")
    parser.add_argument("--out", type=Path, default=Path("docs/results.md"), help="markdown file to write")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace --out and its <out stem>_figures/ folder if they exist (default: refuse)",
    )
    parser.add_argument(
        "--notes",
        type=Path,
        help="hand-written markdown (the discussion): the part before its line '<!-- more -->' "
        "goes under the opening table, the rest under '## Notes' after the tables",
    )
    parser.add_argument("--title", default="Results", help="the page's title")
    parser.add_argument(
        "--controls",
        type=Path,
        action="append",
        default=[],
        metavar="FOLDER",
        help="also put the commanded-order results (RUN/control/*) found below FOLDER in Table IV, "
        "leaving its runs out of the other tables (e.g. policies trained on other demos); "
        "repeatable",
    )
    parser.add_argument(
        "--automoe",
        type=Path,
        action="append",
        default=[],
        metavar="FOLDER",
        help="also compare, per task, the MoE-DP runs below FOLDER (the --auto-moe search's trials "
        "and choice, adaptive runs; as scripts/experiments.py automoe writes them) with the "
        "paper's Table 2 setting among RUNS; repeatable",
    )


def run(args: argparse.Namespace) -> int:
    from moedp.commands import UsageError
    from moedp.commands.checks import check_out

    for option, paths in (
        ("RUNS", args.runs),
        ("--controls", args.controls),
        ("--automoe", args.automoe),
        ("--notes", [args.notes] if args.notes else []),
    ):
        for path in paths:
            if not path.exists():
                raise UsageError(f"{'' if option == 'RUNS' else option + ' '}{path}: no such file or folder")
    from moedp.atomic import atomic_path
    from moedp.report.page import build, figures_dir
    from moedp.report.runs import ReportError

    for path in (args.out, figures_dir(args.out)):
        check_out(path, args.overwrite, "--out")
    try:
        text = build(args.runs, args.out, args.notes, args.title, args.controls, args.automoe)
    except ReportError as err:  # the folders given hold nothing the report can use: the command line's fault
        raise UsageError(str(err)) from None
    with atomic_path(args.out) as tmp:
        tmp.write_text(text)
    figures = figures_dir(args.out)
    print(f"wrote {args.out}" + (f" and its figures in {figures}" if figures.is_dir() else ""))
    return 0
