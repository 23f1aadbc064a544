"""The `moedp` command. Thin by design: it parses arguments and delegates.

Each subcommand is a module of moedp.commands, which exposes `add_arguments(parser)` and
`run(args) -> int`. Only the module of the command given is imported, and those modules keep
heavy imports (torch, diffusers, robosuite, mujoco, h5py, matplotlib) inside `run`, so
`moedp --help` and `moedp COMMAND --help` answer at once (tests/test_cli.py checks the imports).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable

from moedp import __version__

# subcommand -> (module implementing it, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("moedp.commands.demo", "roll out the bundled DP and MoE-DP (or your runs): videos, timeline, success table"),
    "selfcheck": ("moedp.commands.selfcheck", "build DP and MoE-DP, train a few steps, sample actions"),
    "collect": ("moedp.commands.collect", "run a task's scripted expert and save successful demos as robomimic hdf5"),
    "merge": ("moedp.commands.merge", "merge demo files of one task (e.g. from home and from random starts) into one"),
    "replay": ("moedp.commands.replay", "replay a demo's stored states: check obs, render an mp4"),
    "train": ("moedp.commands.train", "train DP or MoE-DP on demonstrations (resumable; accelerate launch for multi-GPU)"),
    "eval": ("moedp.commands.eval", "evaluate a trained run in simulation, nominal and disturbed (eval.json + routing.npz)"),
    "control": ("moedp.commands.control", "roll out a run with its experts commanded by an oracle, a person or a VLM"),
    "analyze": ("moedp.commands.analyze", "skill decomposition of an MoE-DP run: metrics, timelines, skill map, overlay videos"),
    "sweep": ("moedp.commands.sweep", "a task x method x seed grid of training + evaluation runs on Ray Tune (local, or RAY_ADDRESS)"),
    "report": ("moedp.commands.report", "the paper's tables (DP vs MoE-DP, ablation, control) and figures from run folders"),
    "tasks": ("moedp.commands.tasks", "list simulation tasks, their subtasks and disturbance objects"),
    "inspect": ("moedp.commands.inspect", "summarise a demo file (ours, robomimic, MimicGen) or a LeRobot v3 folder: keys, shapes, actions"),
    "serve": ("moedp.commands.serve", "serve a run's policy to a robot over WebSocket (act, reset, expert override)"),
}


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
    try:
        return int(args._run(args) or 0)
    except ModuleNotFoundError as err:  # a plain `pip install moedp` is the robot client only
        if (err.name or "moedp").partition(".")[0] == "moedp":
            raise
        raise SystemExit(f"moedp {args.command}: needs {err.name}, which this install lacks; "
                         "pip install 'moedp[all]' (pyproject.toml lists the extras)") from None


if __name__ == "__main__":
    sys.exit(main())
