"""The `moedp` command. Thin by design: it parses arguments and delegates.

Each subcommand is a module of moedp.commands, which exposes `add_arguments(parser)` and
`run(args) -> int`. Only the module of the command given is imported, and those modules keep
heavy imports (torch, diffusers, robosuite, mujoco, h5py, matplotlib) inside `run`, so
`moedp --help` and `moedp COMMAND --help` answer at once (tests/test_cli.py checks the imports).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Iterable
from typing import NoReturn

from moedp import __version__
from moedp.commands.checks import did_you_mean

# subcommand -> (module implementing it, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": (
        "moedp.commands.demo",
        "roll out the bundled DP and MoE-DP (or your runs): videos, timeline, success table",
    ),
    "selfcheck": ("moedp.commands.selfcheck", "build DP and MoE-DP, train a few steps, sample actions"),
    "collect": (
        "moedp.commands.collect",
        "run a task's scripted expert and save successful demos as robomimic hdf5",
    ),
    "merge": (
        "moedp.commands.merge",
        "merge demo files of one task (e.g. from home and from random starts) into one",
    ),
    "replay": ("moedp.commands.replay", "replay a demo's stored states: check obs, render an mp4"),
    "train": (
        "moedp.commands.train",
        "train DP or MoE-DP on demonstrations (resumable; accelerate launch for multi-GPU)",
    ),
    "eval": (
        "moedp.commands.eval",
        "evaluate a trained run in simulation, nominal and disturbed (eval.json + routing.npz)",
    ),
    "control": (
        "moedp.commands.control",
        "roll out a run with its experts commanded by an oracle, a person or a VLM",
    ),
    "analyze": (
        "moedp.commands.analyze",
        "skill decomposition of an MoE-DP run: metrics, timelines, skill map, overlay videos",
    ),
    "sweep": (
        "moedp.commands.sweep",
        "a task x method x seed grid of training + evaluation runs on Ray Tune (local, or RAY_ADDRESS)",
    ),
    "report": (
        "moedp.commands.report",
        "the paper's tables (DP vs MoE-DP, ablation, control) and figures from run folders",
    ),
    "compare": (
        "moedp.commands.compare",
        "two sets of runs side by side, seed for seed (e.g. fp32 against bf16)",
    ),
    "export": (
        "moedp.commands.export",
        "finished runs' small files and float16 weights, for committing (moedp report reads them)",
    ),
    "tasks": ("moedp.commands.tasks", "list simulation tasks, their subtasks and disturbance objects"),
    "inspect": (
        "moedp.commands.inspect",
        "summarise a demo file (ours, robomimic, MimicGen) or a LeRobot v3 folder: keys, shapes, actions",
    ),
    "serve": (
        "moedp.commands.serve",
        "serve a run's policy to a robot over WebSocket (act, reset, expert override)",
    ),
}


def chosen_command(argv: list[str]) -> str | None:
    """The subcommand named in argv (the top-level parser has no option taking a value)."""
    return next((a for a in argv if a in COMMANDS), None)


class Parser(argparse.ArgumentParser):
    """argparse with one voice: an error is one line `moedp COMMAND: error: ...` (exit 2), and an
    unknown choice or option gets a "did you mean"."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)

    def _check_value(self, action: argparse.Action, value) -> None:
        if action.choices is not None and value not in action.choices:
            choices = [str(c) for c in action.choices]
            raise argparse.ArgumentError(
                action,
                f"invalid choice: {value!r}{did_you_mean(value, choices)} (choose from {', '.join(choices)})",
            )


def build_parser(full: Iterable[str] = COMMANDS) -> argparse.ArgumentParser:
    """The CLI with every command's one-line help; the modules of the commands in `full` are
    imported and their arguments added (all by default)."""
    parser = Parser(
        prog="moedp",
        description=(
            "Mixture-of-Experts enhanced Diffusion Policy: tasks, training, evaluation, analysis, control."
        ),
        epilog="Errors: exit status 2 for a command line that cannot work as given (checked before anything "
        "loads), 1 for work that failed.",
    )
    parser.add_argument("--version", action="version", version=f"moedp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        if name in full:
            module = importlib.import_module(module_name)
            module.add_arguments(cmd)
            cmd.set_defaults(_run=module.run, _hints=getattr(module, "option_hints", None))
    return parser


def command_parser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser:
    return parser._subparsers._group_actions[0].choices[command]


def unknown_arguments_hint(command_parser: argparse.ArgumentParser, extras: list[str], hints) -> str:
    """'; did you mean ...?' for the first unknown option: a close option of the command, or what
    the command suggests for it (moedp train: `--lr 1e-3` -> `--set optim.lr=1e-3`)."""
    for i, extra in enumerate(extras):
        if not extra.startswith("-"):
            continue
        option, _, value = extra.partition("=")
        if not value and i + 1 < len(extras) and not extras[i + 1].startswith("-"):
            value = extras[i + 1]
        options = [
            s for a in command_parser._actions if a.help != argparse.SUPPRESS for s in a.option_strings
        ]
        suggestions = list(hints(option, value)) if hints else []
        hint = did_you_mean(option, options, cutoff=0.75) or (
            f"; did you mean {' or '.join(suggestions)}?" if suggestions else did_you_mean(option, options)
        )
        if hint:
            return hint
    return ""


def _voice(command: str, text: str) -> str:
    """`moedp COMMAND: error: MESSAGE` from a message with or without an older prefix
    ("moedp train: ...", "moedp train --resume: ...", "moedp eval: error: ...")."""
    match = re.match(rf"moedp {re.escape(command)}(?: (--[\w-]+))?: (?:error: )?", text)
    if match:
        text = (f"{match.group(1)}: " if match.group(1) else "") + text[match.end() :]
    return f"moedp {command}: error: {text}"


class _Exited(SystemExit):
    """A command's error, said: `str()` is the line printed, `code` the exit status."""

    def __init__(self, line: str, status: int):
        super().__init__(line)
        self.code = status


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = chosen_command(argv)
    parser = build_parser([command] if command else [])
    args, extras = parser.parse_known_args(argv)
    if args.command is None:
        if extras:
            parser.error(f"unrecognized arguments: {' '.join(extras)}")
        parser.print_help()
        return 0
    if extras:
        chosen = command_parser(parser, args.command)
        chosen.error(
            f"unrecognized arguments: {' '.join(extras)}{unknown_arguments_hint(chosen, extras, args._hints)}"
        )
    try:
        return int(args._run(args) or 0)
    except SystemExit as exit_:
        if not isinstance(exit_.code, str):  # a status (argparse's 2, a command's own) is passed on
            raise
        line = _voice(args.command, exit_.code)
        print(line, file=sys.stderr, flush=True)
        raise _Exited(line, getattr(exit_, "status", 1)) from None
    except Exception as err:
        if isinstance(err, ModuleNotFoundError):
            _missing_extra(args.command, err)
        errors = sys.modules.get("moedp.errors")  # the libraries' one-line errors, if a library raised one
        if errors is None or not isinstance(err, errors.MoedpError) or getattr(args, "debug", False):
            raise
        line = _voice(args.command, str(err))
        print(line, file=sys.stderr, flush=True)
        raise _Exited(line, 1) from None


def _missing_extra(command: str, err: ModuleNotFoundError) -> None:
    """A plain `pip install moedp` is the robot client only: name the extra to install."""
    if (err.name or "moedp").partition(".")[0] != "moedp":
        line = _voice(
            command,
            f"needs {err.name}, which this install lacks; pip install 'moedp[all]' "
            "(pyproject.toml lists the extras)",
        )
        print(line, file=sys.stderr, flush=True)
        raise _Exited(line, 1) from None


if __name__ == "__main__":
    sys.exit(main())
