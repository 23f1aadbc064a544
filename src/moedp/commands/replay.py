"""`moedp replay FILE`: replay a demo's stored states, check obs, render an mp4 (moedp.replay)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="dataset .hdf5 written by `moedp collect`")
    parser.add_argument("--demo", default="0", help="demo index (0) or name (demo_0); default 0")
    parser.add_argument("--video", type=Path, default=None, help="write the replay to this .mp4")
    parser.add_argument("--overwrite", action="store_true", help="replace --video if it exists (default: refuse)")
    parser.add_argument("--camera", default="agentview", help="camera to render (default agentview)")
    parser.add_argument("--size", type=int, default=256, help="video frame size in pixels (default 256)")
    parser.add_argument("--tolerance", type=float, default=1e-6,
                        help="fail when a low-dim obs deviates more than this (default 1e-6)")


def run(args: argparse.Namespace) -> int:
    from moedp.data.hdf5 import DatasetError
    from moedp.replay import is_image_key, replay

    demo = int(args.demo) if args.demo.isdigit() else args.demo
    try:
        deviation = replay(args.file, demo, video=args.video, camera=args.camera, size=args.size,
                           overwrite=args.overwrite)
    except (DatasetError, FileNotFoundError, ValueError) as err:
        print(f"moedp replay: error: {err}")
        return 1
    print(f"{args.file} {demo}: max |stored obs - obs recomputed from states|")
    for key, value in deviation.items():
        print(f"  {key:28s} {value:.3g}{'  (mean |pixel diff| of the worst frame)' if is_image_key(key) else ''}")
    if args.video is not None:
        print(f"wrote {args.video}")
    worst = max((v for k, v in deviation.items() if not is_image_key(k)), default=0.0)
    if worst > args.tolerance:
        print(f"low-dim obs deviate by {worst:.3g} > --tolerance {args.tolerance:g}: states and obs disagree")
        return 1
    return 0
