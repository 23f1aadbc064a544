"""`moedp analyze`: skill decomposition of an MoE-DP run (moedp.analysis.analyze)."""

from __future__ import annotations

import argparse
from pathlib import Path

from moedp.commands import conditions, deprecated_alias, positive
from moedp.run_folder import CHECKPOINT_HELP
from moedp.run_folder.skill_map import DEFAULT_SHARE_THRESHOLD

DEFAULT_TIMELINES = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", type=Path, required=True, help="MoE-DP run folder written by `moedp train`")
    parser.add_argument("--eval", type=Path, default=None,
                        help="evaluation folder (eval.json + routing.npz); default: the newest under RUN/eval")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default RUN/analysis)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier analysis in that folder (default: refuse)")
    parser.add_argument("--checkpoint", default=None, help="policy used on the demos and for videos: " + CHECKPOINT_HELP)
    parser.add_argument("--timelines", type=int, default=DEFAULT_TIMELINES,
                        help=f"timeline PNGs per record: the first K demos and K episodes per condition (default {DEFAULT_TIMELINES})")
    parser.add_argument("--share-threshold", type=float, default=DEFAULT_SHARE_THRESHOLD,
                        help=f"skill map: keep experts with at least this share of a subtask (default {DEFAULT_SHARE_THRESHOLD})")
    parser.add_argument("--video", action="store_true", help="also re-run episodes and write overlay videos")
    parser.add_argument("--video-episodes", type=int, default=1, help="overlay videos to write (episodes 0..K-1)")
    parser.add_argument("--video-condition", type=conditions, default=None,
                        help="disturbed condition shown beside nominal, e.g. disturbed:red_cube (default: the first)")
    max_episode_steps = parser.add_argument("--max-episode-steps", type=positive(int), default=None,
                                            help="cut the video episodes after this many env steps")
    deprecated_alias(parser, "--max-steps", max_episode_steps)
    parser.add_argument("--workers", type=int, default=2, help="env workers for the video episodes (default 2)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")


def run(args: argparse.Namespace) -> int:
    import torch

    from moedp.analysis.analyze import analyze, format_summary
    from moedp.analysis.runs import AnalysisError
    from moedp.data.hdf5 import DatasetError
    from moedp.evaluation.loop import EvalError
    from moedp.evaluation.conditions import ConditionError
    from moedp.policy.checkpoint import CheckpointError
    from moedp.run_folder import RunFolderError

    torch.set_num_threads(args.threads)
    try:
        analysis = analyze(args.run, eval_dir=args.eval, out=args.out, overwrite=args.overwrite,
                           checkpoint=args.checkpoint, timelines=args.timelines,
                           share_threshold=args.share_threshold, video=args.video, video_episodes=args.video_episodes,
                           video_condition=args.video_condition, max_episode_steps=args.max_episode_steps,
                           workers=args.workers)
    except (AnalysisError, RunFolderError, ConditionError, CheckpointError, DatasetError, EvalError,
            FileNotFoundError) as err:
        print(f"moedp analyze: error: {err}")
        return 1
    for warning in analysis["warnings"]:
        print(f"moedp analyze: warning: {warning}")
    print(format_summary(analysis))
    print(f"wrote {analysis['out']}/analysis.json, {len(analysis['figures'])} figures"
          + (f", {len(analysis['videos'])} videos" if analysis["videos"] else ""))
    return 0
