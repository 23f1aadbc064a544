"""`moedp collect`: scripted expert demos into a robomimic hdf5 file (moedp.demos.collect)."""

from __future__ import annotations

import argparse
from pathlib import Path

from moedp.commands import positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, help="simulation task (moedp tasks lists them)")
    parser.add_argument(
        "--episodes", type=positive(int), required=True, help="number of successful demos to keep"
    )
    parser.add_argument("--out", type=Path, required=True, help="output .hdf5 path (written atomically)")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace --out if it exists (default: refuse)"
    )
    parser.add_argument(
        "--observations",
        default="lowdim",
        choices=("lowdim", "image"),
        help="lowdim: proprio + object state; image: also agentview and wrist cameras",
    )
    parser.add_argument(
        "--workers", type=positive(int), default=2, help="parallel worker processes (default 2)"
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed; same seed gives the same file")
    parser.add_argument(
        "--start-spread",
        type=float,
        default=0.0,
        metavar="M",
        help="start each demo from a random gripper position up to M metres from home "
        "(recorded from there; default 0: from home)",
    )
    parser.add_argument(
        "--skill-starts",
        type=float,
        default=0.0,
        metavar="P",
        help="with --start-spread: before each skill (the first included) with probability P, "
        "move the gripper to such a random start and begin a new demo there (default 0)",
    )
    parser.add_argument(
        "--start-around",
        default="home",
        choices=("home", "objects"),
        help="with --start-spread: random starts around home (default), or around home and "
        "the points at home's height above every object and fixture",
    )
    parser.add_argument(
        "--max-attempts",
        type=positive(int),
        default=None,
        help="give up after this many episodes (default: 2 * episodes + 10)",
    )


def run(args: argparse.Namespace) -> int:
    from moedp.commands import CommandError
    from moedp.commands.checks import check_out, check_task

    check_task(args.task)  # before robosuite loads
    check_out(args.out, args.overwrite, "--out")

    from moedp.demos.collect import CollectError, RandomStarts, collect

    try:
        stats = collect(
            args.task,
            args.episodes,
            args.out,
            observations=args.observations,
            workers=args.workers,
            seed=args.seed,
            max_attempts=args.max_attempts,
            overwrite=args.overwrite,
            starts=RandomStarts(args.start_spread, args.skill_starts, args.start_around),
        )
    except CollectError as err:
        raise CommandError(str(err)) from None
    except KeyboardInterrupt:
        print(f"moedp collect: interrupted; nothing written to {args.out}")
        return 130
    print(
        f"{args.task}: {stats.successes}/{stats.attempts} attempts succeeded "
        f"({stats.success_rate:.0%}); wrote {stats.steps} steps in {stats.demos} demos to {args.out} "
        f"in {stats.seconds:.0f} s ({stats.episodes_per_minute:.1f} episodes/min)"
    )
    return 0
