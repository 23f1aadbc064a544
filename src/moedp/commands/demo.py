"""`moedp demo`: the bundled DP and MoE-DP (or your runs) side by side: videos, timeline, success table (moedp.demo)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from moedp.commands import conditions, deprecated_alias, positive
from moedp.policy.precision import PRECISION_HELP, PRECISIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, action="append", default=None,
                        help="a run folder (the checkpoint rule: best, else latest) or a policy folder; repeat for "
                             "two (default: the bundled DP and MoE-DP)")
    parser.add_argument("--task", help="task to run (default: the run's task, or the bundled policies' kitchen_cleanup)")
    parser.add_argument("--condition", type=conditions,
                        help="disturbed condition (default: the task's first disturbance object)")
    parser.add_argument("--episodes", type=positive(int), default=3, help="episodes per condition and policy (default 3)")
    parser.add_argument("--workers", type=positive(int), default=2, help="env worker processes (default 2)")
    max_episode_steps = parser.add_argument("--max-episode-steps", type=positive(int), default=None,
                                            help="cut episodes after this many env steps (quick checks)")
    deprecated_alias(parser, "--max-steps", max_episode_steps)
    parser.add_argument("--out", type=Path, default=Path("moedp-demo"), help="output folder (default ./moedp-demo)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier demo in that folder (default: refuse)")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help=PRECISION_HELP)


def run(args: argparse.Namespace) -> int:
    from moedp.demo import DemoError, demo
    from moedp.evaluation.conditions import ConditionError
    from moedp.evaluation.loop import EvalError
    from moedp.policy import CheckpointError

    try:
        return demo(args.checkpoint, args.task, args.condition, episodes=args.episodes, workers=args.workers,
                    max_episode_steps=args.max_episode_steps, out=args.out, overwrite=args.overwrite,
                    precision=args.precision)
    except (DemoError, ConditionError, EvalError, CheckpointError) as err:
        print(f"moedp demo: {err}", file=sys.stderr)
        return 2
