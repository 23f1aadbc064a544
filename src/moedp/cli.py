"""The `moedp` command. Thin by design: it parses arguments and delegates.

Each subcommand lives in its own module, which exposes `add_arguments(parser)` and
`run(args) -> int`. Only the module of the command given is imported, and those modules keep
heavy imports (torch, diffusers, robosuite, mujoco, h5py, matplotlib) inside `run`, so
`moedp --help` and `moedp COMMAND --help` answer at once (tests/test_cli.py checks the imports).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable
from pathlib import Path

from moedp import __version__

# subcommand -> (module implementing it, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("moedp.demo", "roll out the bundled DP and MoE-DP (or your runs): videos, timeline, success table"),
    "selfcheck": ("moedp.selfcheck", "build DP and MoE-DP, train a few steps, sample actions"),
    "collect": ("moedp.collect", "run a task's scripted expert and save successful demos as robomimic hdf5"),
    "replay": ("moedp.replay", "replay a demo's stored states: check obs, render an mp4"),
    "train": ("moedp.train", "train DP or MoE-DP on demonstrations (resumable; accelerate launch for multi-GPU)"),
    "eval": ("moedp.evaluate", "evaluate a trained run in simulation, nominal and disturbed (eval.json + routing.npz)"),
    "control": ("moedp.control.command", "roll out a run with its experts commanded by an oracle, a person or a VLM"),
    "analyze": ("moedp.analysis.analyze", "skill decomposition of an MoE-DP run: metrics, timelines, skill map, overlay videos"),
    "report": ("moedp.report.command", "the paper's tables (DP vs MoE-DP, ablation, control) and figures from run folders"),
    "tasks": ("moedp.tasks", "list simulation tasks, their subtasks and disturbance objects"),
    "inspect": ("moedp.data.inspect", "summarise a demo file (ours, robomimic, MimicGen) or a LeRobot v3 folder: keys, shapes, actions"),
    "serve": ("moedp.serve.command", "serve a run's policy to a robot over WebSocket (act, reset, expert override)"),
}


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


def refuse_existing(path: Path, overwrite: bool, error: type[Exception], alternative: str = "") -> None:
    """Earlier output is replaced only when asked: unless `overwrite`, an existing `path` raises
    `error` with the one wording every command uses (call it before any long work starts)."""
    if not overwrite and path.exists():
        raise error(f"{path} already exists; pass --overwrite to replace it" + (f", or {alternative}" if alternative else ""))


def chosen_command(argv: list[str]) -> str | None:
    """The subcommand named in argv (the top-level parser has no option taking a value)."""
    return next((a for a in argv if a in COMMANDS), None)


def build_parser(full: Iterable[str] = COMMANDS) -> argparse.ArgumentParser:
    """The CLI with every command's one-line help; the modules of the commands in `full` are
    imported and their arguments added (all by default)."""
    parser = argparse.ArgumentParser(
        prog="moedp",
        description="Mixture-of-Experts enhanced Diffusion Policy: tasks, training, evaluation, analysis, control.",
    )
    parser.add_argument("--version", action="version", version=f"moedp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        if name in full:
            module = importlib.import_module(module_name)
            module.add_arguments(cmd)
            cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = chosen_command(argv)
    parser = build_parser([command] if command else [])
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
