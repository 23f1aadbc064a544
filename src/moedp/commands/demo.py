"""`moedp demo`: the bundled DP and MoE-DP (or your runs) side by side: videos, timeline, success
table (moedp.apps.demo)."""

from __future__ import annotations

import argparse
from pathlib import Path

from moedp.commands import CHECKPOINT_HELP, add_max_episode_steps, conditions, positive
from moedp.policy.precision import PRECISION_HELP, PRECISIONS

BUNDLED_TASK = (
    "kitchen_cleanup"  # the bundled policies' task (moedp.apps.demo.BUNDLED_TASK; tests/test_cli_voice.py)
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=None,
        help=CHECKPOINT_HELP + "; repeat for two (default: the bundled DP and MoE-DP; demo has no --run)",
    )
    parser.add_argument(
        "--task", help="task to run (default: the run's task, or the bundled policies' kitchen_cleanup)"
    )
    parser.add_argument(
        "--condition",
        type=conditions,
        help="disturbed condition (default: the task's first disturbance object)",
    )
    parser.add_argument(
        "--episodes", type=positive(int), default=3, help="episodes per condition and policy (default 3)"
    )
    parser.add_argument("--workers", type=positive(int), default=2, help="env worker processes (default 2)")
    add_max_episode_steps(parser, "cut episodes after this many env steps (quick checks)")
    parser.add_argument(
        "--out", type=Path, default=Path("moedp-demo"), help="output folder (default ./moedp-demo)"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an earlier demo in that folder (default: refuse)"
    )
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help=PRECISION_HELP)


def run(args: argparse.Namespace) -> int:
    from moedp.commands import CommandError, UsageError
    from moedp.commands.checks import check_conditions, check_out, check_policy_path, check_task

    # every option and file checked before torch, the policies or the simulator load
    if args.checkpoint and len(args.checkpoint) > 2:
        raise UsageError(
            f"--checkpoint given {len(args.checkpoint)} times; the demo compares at most two policies"
        )
    found = [check_policy_path(c) for c in args.checkpoint or []]
    task = args.task or next((t for _, t in found if t), None) or (None if found else BUNDLED_TASK)
    if task is None:
        raise UsageError("--task is needed: a bare policy folder does not say which task it was trained on")
    check_task(task)
    if args.condition is not None and not [
        c for c in check_conditions(task, args.condition) if c != "nominal"
    ]:
        raise UsageError(
            f"--condition {args.condition}: expected a disturbed condition (nominal is always run)"
        )
    check_out(args.out / "results.md", args.overwrite, "--out", "--out DIR")

    from moedp.apps.demo import DemoError, demo
    from moedp.evaluation.conditions import ConditionError
    from moedp.evaluation.loop import EvalError
    from moedp.policy import CheckpointError

    try:
        return demo(
            [d for d, _ in found] or None,
            task,
            args.condition,
            episodes=args.episodes,
            workers=args.workers,
            max_episode_steps=args.max_episode_steps,
            out=args.out,
            overwrite=args.overwrite,
            precision=args.precision,
        )
    except (DemoError, ConditionError, EvalError, CheckpointError) as err:
        raise CommandError(str(err)) from None
