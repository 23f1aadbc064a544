"""`moedp analyze`: skill decomposition of an MoE-DP run (moedp.analysis.analyze)."""

from __future__ import annotations

import argparse
from pathlib import Path

from moedp.commands import (
    CHECKPOINT_DEFAULT,
    CHECKPOINT_HELP,
    RUN_HELP,
    add_max_episode_steps,
    conditions,
    non_negative,
    positive,
)
from moedp.skills.skill_map import DEFAULT_SHARE_THRESHOLD

DEFAULT_TIMELINES = 3


def share(text: str) -> float:
    """argparse type for --share-threshold: a number in [0, 1]."""
    value = float(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


share.__name__ = "float"  # argparse names the type in its "invalid float value" message


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="MoE-DP " + RUN_HELP)
    parser.add_argument(
        "--eval",
        type=Path,
        default=None,
        help="evaluation folder (eval.json + routing.npz); default: the newest under RUN/eval",
    )
    parser.add_argument("--out", type=Path, default=None, help="output folder (default RUN/analysis)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an earlier analysis in that folder (default: refuse)",
    )
    parser.add_argument(
        "--checkpoint",
        default=None,
        help="policy used on the demos and for videos: " + CHECKPOINT_HELP + CHECKPOINT_DEFAULT,
    )
    parser.add_argument(
        "--timelines",
        type=non_negative,
        default=DEFAULT_TIMELINES,
        help=(
            f"timeline PNGs per record: the first K demos and K episodes per condition "
            f"(default {DEFAULT_TIMELINES})"
        ),
    )
    parser.add_argument(
        "--share-threshold",
        type=share,
        default=DEFAULT_SHARE_THRESHOLD,
        help=(
            f"skill map: keep experts with at least this share of a subtask "
            f"(default {DEFAULT_SHARE_THRESHOLD})"
        ),
    )
    parser.add_argument("--video", action="store_true", help="also re-run episodes and write overlay videos")
    parser.add_argument(
        "--video-episodes",
        type=non_negative,
        default=1,
        help="overlay videos to write with --video (episodes 0..K-1; default 1)",
    )
    parser.add_argument(
        "--video-condition",
        type=conditions,
        default=None,
        help="disturbed condition shown beside nominal, e.g. disturbed:red_cube (default: the first)",
    )
    add_max_episode_steps(parser, "cut the video episodes after this many env steps")
    parser.add_argument(
        "--workers", type=positive(int), default=2, help="env workers for the video episodes (default 2)"
    )
    parser.add_argument("--threads", type=positive(int), default=1, help="torch threads (default 1)")


def run(args: argparse.Namespace) -> int:
    from moedp.commands import UsageError
    from moedp.commands.checks import check_conditions, check_out, check_run
    from moedp.run_folder import is_moe_run

    # every option and file checked before torch, the policy, the demos or the simulator load
    checked = check_run(args.run, args.checkpoint, need_task=False)
    if not is_moe_run(checked.config):
        raise UsageError(
            f"--run {args.run}: a {checked.config.get('method', 'dp')} run has no router to analyse; "
            "moedp analyze needs an MoE-DP run"
        )
    check_out((args.out or checked.run.analysis_dir) / "analysis.json", args.overwrite, "--out", "--out DIR")
    if args.eval is not None and not (args.eval / "eval.json").is_file():
        raise UsageError(
            f"--eval {args.eval}: {'no eval.json' if args.eval.is_dir() else 'no such folder'}; "
            "expected an evaluation folder (eval.json + routing.npz)"
        )
    if args.video_condition is not None and set(args.video_condition.split(",")) == {"nominal"}:
        raise UsageError(
            f"--video-condition {args.video_condition!r}: expected a disturbed condition, "
            "e.g. disturbed:red_cube (nominal is always the left panel)"
        )
    if args.video and args.video_episodes:
        if not checked.task:
            raise UsageError(f"--video: {checked.run.config_path} names no simulation task to re-run")
        check_conditions(checked.task, args.video_condition or "disturbed", "--video-condition")

    import torch

    from moedp.analysis import AnalysisError
    from moedp.analysis.analyze import analyze, format_summary
    from moedp.commands import CommandError
    from moedp.data.hdf5 import DatasetError
    from moedp.evaluation.conditions import ConditionError
    from moedp.evaluation.loop import EvalError
    from moedp.policy.checkpoint import CheckpointError
    from moedp.run_folder import RunFolderError

    torch.set_num_threads(args.threads)
    try:
        analysis = analyze(
            args.run,
            eval_dir=args.eval,
            out=args.out,
            overwrite=args.overwrite,
            checkpoint=args.checkpoint,
            timelines=args.timelines,
            share_threshold=args.share_threshold,
            video=args.video,
            video_episodes=args.video_episodes,
            video_condition=args.video_condition,
            max_episode_steps=args.max_episode_steps,
            workers=args.workers,
        )
    except (
        AnalysisError,
        RunFolderError,
        ConditionError,
        CheckpointError,
        DatasetError,
        EvalError,
        FileNotFoundError,
    ) as err:
        raise CommandError(str(err)) from None
    for warning in analysis["warnings"]:
        print(f"moedp analyze: warning: {warning}")
    print(format_summary(analysis))
    print(
        f"wrote {analysis['out']}/analysis.json, {len(analysis['figures'])} figures"
        + (f", {len(analysis['videos'])} videos" if analysis["videos"] else "")
        + f"; skill map {checked.run.skill_map_out_path}"
    )
    return 0
