"""`moedp replay FILE`: replay a demo's stored states, check obs, render an mp4 (moedp.demos.replay)."""

from __future__ import annotations

import argparse
from pathlib import Path

from moedp.commands import positive


def non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0:  # also refuses NaN
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


non_negative_float.__name__ = "float"  # argparse names the type in its "invalid float value" message


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="dataset .hdf5 written by `moedp collect`")
    parser.add_argument("--demo", default="0", help="demo index (0) or name (demo_0); default 0")
    parser.add_argument("--video", type=Path, default=None, help="write the replay to this .mp4")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace --video if it exists (default: refuse)"
    )
    parser.add_argument("--camera", default="agentview", help="camera to render (default agentview)")
    parser.add_argument(
        "--size", type=positive(int), default=256, help="video frame size in pixels (default 256)"
    )
    parser.add_argument(
        "--tolerance",
        type=non_negative_float,
        default=1e-6,
        help="fail when a low-dim obs deviates more than this (default 1e-6)",
    )


def run(args: argparse.Namespace) -> int:
    from moedp.commands import CommandError, UsageError
    from moedp.commands.checks import check_out

    if not args.file.is_file():
        raise UsageError(f"{args.file}: no such file; expected an hdf5 demo file written by `moedp collect`")
    if args.video is not None:
        check_out(args.video, args.overwrite, "--video")

    from moedp.data.hdf5 import DatasetError
    from moedp.demos.replay import is_image_key, replay

    demo = int(args.demo) if args.demo.isdigit() else args.demo
    try:
        deviation = replay(
            args.file, demo, video=args.video, camera=args.camera, size=args.size, overwrite=args.overwrite
        )
    except (DatasetError, FileNotFoundError, ValueError) as err:
        raise CommandError(str(err)) from None
    print(f"{args.file} {demo}: max |stored obs - obs recomputed from states|")
    for key, value in deviation.items():
        print(
            f"  {key:28s} "
            f"{value:.3g}{'  (mean |pixel diff| of the worst frame)' if is_image_key(key) else ''}"
        )
    if args.video is not None:
        print(f"wrote {args.video}")
    worst = max((v for k, v in deviation.items() if not is_image_key(k)), default=0.0)
    if worst > args.tolerance:
        print(f"low-dim obs deviate by {worst:.3g} > --tolerance {args.tolerance:g}: states and obs disagree")
        return 1
    return 0
