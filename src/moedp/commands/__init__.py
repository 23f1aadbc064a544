"""The `moedp` subcommands: one module each, with `add_arguments(parser)` and `run(args) -> int`.

Only this package and moedp.cli parse arguments. A command module imports nothing heavy at the
top (torch, robosuite, mujoco, h5py, matplotlib): it imports the library it drives inside `run`,
so `moedp --help` and `moedp COMMAND --help` answer at once (tests/test_cli.py checks it).

One flag vocabulary across commands:
  --checkpoint            best, latest or a policy folder (moedp.run_folder's rule when left out)
  --condition             the condition grammar of moedp.evaluation.conditions
  --num-inference-steps   denoising steps at sampling time (was --steps)
  --max-episode-steps     cut episodes short, in env steps (was --max-steps in eval, control, demo, analyze)
  --max-train-steps       stop training after this many optimiser steps (was --max-steps in train)
Old spellings still work, hidden from --help, and warn once.

One voice (cli.main prints it): a command raises `UsageError` (exit 2: the command line asks for
something that cannot be done as given; checked before anything loads) or `CommandError` (exit 1:
the work started and failed) with a message naming the option or file; the user sees one line
`moedp COMMAND: error: MESSAGE` on stderr, as argparse's own errors.
"""

from __future__ import annotations

import argparse
import sys

from moedp.evaluation.conditions import ConditionError, check_conditions

_warned: set[str] = set()

CHECKPOINT_HELP = (
    "which weights: best or latest of --run, or a run folder (its best, else latest), a training "
    "checkpoint (RUN/checkpoints/<name>) or a policy folder, each a path or a Hub repo id org/name"
)
CHECKPOINT_DEFAULT = " (default: best if the run has one, else latest)"
RUN_HELP = "run folder written by `moedp train` (runs/NAME), or a Hugging Face repo id org/name"


class CommandError(SystemExit):
    """The command started its work and failed: exit status 1 (cli.main prints the one line)."""

    status = 1


class UsageError(CommandError):
    """The command line asks for something that cannot be done as given: exit status 2."""

    status = 2


def positive(kind: type = int):
    """argparse type for counts, sizes and durations: a number > 0. Zero or a negative value is a
    one-line error, never a silent default."""

    def parse(text: str):
        value = kind(text)
        if not value > 0:  # also refuses NaN
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its "invalid int value" message
    return parse


def non_negative(text: str) -> int:
    """argparse type for counts that may be zero (videos to write, timelines to draw)."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


non_negative.__name__ = "int"  # argparse names the type in its "invalid int value" message


def conditions(text: str) -> str:
    """argparse type for --condition: the condition grammar, checked before any work starts."""
    try:
        return check_conditions(text)
    except ConditionError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


class _DeprecatedAlias(argparse.Action):
    def __init__(self, option_strings, dest, new: str, **kwargs):
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        if option_string not in _warned:
            _warned.add(option_string)
            print(
                f"moedp {parser.prog.split()[-1]}: {option_string} is deprecated; use {self.new}",
                file=sys.stderr,
            )
        setattr(namespace, self.dest, values)


def deprecated_alias(parser: argparse.ArgumentParser, old: str, new: argparse.Action) -> None:
    """Accept `old` as a hidden spelling of the option `new` (what add_argument returned); it warns once."""
    parser.add_argument(
        old,
        dest=new.dest,
        type=new.type,
        choices=new.choices,
        metavar=new.metavar,
        action=_DeprecatedAlias,
        new=new.option_strings[0],
        default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )


def add_sampling_options(parser: argparse.ArgumentParser) -> None:
    """--sampler and --num-inference-steps (and its old spelling --steps), by default the run's own."""
    parser.add_argument(
        "--sampler", choices=("ddpm", "ddim"), default=None, help="default: the run's eval.sampler"
    )
    inference_steps = parser.add_argument(
        "--num-inference-steps",
        type=positive(int),
        default=None,
        help="denoising steps (default: the run's, else the sampler's)",
    )
    deprecated_alias(parser, "--steps", inference_steps)


def add_max_episode_steps(parser: argparse.ArgumentParser, help: str) -> None:
    """--max-episode-steps (and its old spelling --max-steps): cut episodes short, in env steps."""
    max_episode_steps = parser.add_argument(
        "--max-episode-steps", type=positive(int), default=None, help=help
    )
    deprecated_alias(parser, "--max-steps", max_episode_steps)
