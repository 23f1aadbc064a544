"""`moedp selfcheck`: train a small DP and MoE-DP on a synthetic problem and sample (moedp.apps.selfcheck)."""

from __future__ import annotations

import argparse

from moedp.commands import deprecated_alias, positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    steps = parser.add_argument(
        "--max-train-steps", type=positive(int), default=300, help="training steps per policy (default 300)"
    )
    deprecated_alias(parser, "--steps", steps)
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the synthetic data and both policies (default 0)"
    )


def run(args: argparse.Namespace) -> int:
    from moedp.apps.selfcheck import selfcheck

    return selfcheck(args.max_train_steps, args.seed)
