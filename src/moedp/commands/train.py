"""`moedp train`: train DP or MoE-DP on demonstrations (moedp.training.trainer)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from moedp.commands import CommandError, UsageError, deprecated_alias, positive
from moedp.run_folder import RunFolder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from moedp.policy.variants import MOE_DP, VARIANTS, variants_help
    from moedp.training.presets import PRESETS

    parser.add_argument("--task", help="simulation task (moedp tasks); its demos default to data/<task>.hdf5")
    parser.add_argument(
        "--dataset",
        help="demonstrations: an hdf5 file (ours, robomimic or MimicGen layout), a "
        "LeRobot v3 folder, or a Hugging Face dataset repo id org/name[@revision][/FILE.hdf5]",
    )
    parser.add_argument("--policy", choices=list(VARIANTS), default=MOE_DP, help=variants_help())
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="cpu_lowdim",
        help="the settings --set starts from: cpu_lowdim (default; state only, sized for 2 cores), "
        "cpu_image (both cameras, small; CPU smoke scale), paper_image (the paper's; a GPU job)",
    )
    parser.add_argument("--out", help="run folder to create, e.g. runs/table_cleanup_moe")
    parser.add_argument("--seed", type=int, default=None, help="default 0 (a resumed run keeps its own)")
    parser.add_argument("--num-demos", type=positive(int), help="train on the first N demos of the file")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set optim.lr=3e-4 --set policy.moe.top_k=1; "
        "--print-config shows every key",
    )
    parser.add_argument(
        "--set-file",
        type=Path,
        metavar="FILE",
        help="KEY=VALUE lines applied before --set ('#' starts a comment), e.g. the best.set of "
        "moedp sweep --auto-moe",
    )
    parser.add_argument(
        "--resume", metavar="RUN", help="continue the run in this folder from its last checkpoint"
    )
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the resolved config as JSON (every --set key) and exit, training and writing nothing",
    )
    max_train_steps = parser.add_argument(
        "--max-train-steps",
        type=positive(int),
        help="stop (with a checkpoint) after this many optimiser steps in total",
    )
    deprecated_alias(parser, "--max-steps", max_train_steps)
    parser.add_argument(
        "--debug", action="store_true", help="show the traceback of a dataset or checkpoint error"
    )


KEY_ALIASES = {
    "learning_rate": "lr",
    "epochs": "num_epochs",
    "batch": "batch_size",
    "experts": "num_experts",
    "topk": "top_k",
    "steps": "max_steps",
}  # what people type from other trainers


def option_hints(option: str, value: str) -> list[str]:
    """What an unknown option probably meant: `--lr 1e-3` -> `--set optim.lr=1e-3`."""
    import difflib

    name = option.lstrip("-").replace("-", "_")
    name = KEY_ALIASES.get(name, name)
    leaves: dict[str, list[str]] = {}
    for key in set_keys(leaves_only=True):
        leaves.setdefault(key.rpartition(".")[2], []).append(key)
    if name in leaves:
        keys = leaves[name]
    else:
        keys = [
            key
            for leaf in difflib.get_close_matches(name, list(leaves), n=1, cutoff=0.8)
            for key in leaves[leaf]
        ]
        keys += difflib.get_close_matches(name, [k for ks in leaves.values() for k in ks], n=1, cutoff=0.8)
    return [f"--set {key}={value or 'VALUE'}" for key in dict.fromkeys(keys)][:3]


def set_keys(preset: str = "cpu_lowdim", method: str = "moe_dp", leaves_only: bool = False) -> list[str]:
    """Every KEY that --set accepts, dotted (a dict field's own entries included); `leaves_only`:
    only keys of values, not of sections, and not those with their own option (--task, --seed, ...)."""
    from moedp.training.presets import make_preset

    def walk(node: dict, prefix: str) -> list[str]:
        keys = []
        for key, value in node.items():
            if not (leaves_only and isinstance(value, dict) and value):
                keys.append(prefix + key)
            if isinstance(value, dict):
                keys += walk(value, f"{prefix}{key}.")
        return keys

    keys = walk(make_preset(preset, None, method).to_dict(), "")
    return [k for k in keys if k not in OWN_OPTIONS] if leaves_only else keys


OWN_OPTIONS = ("task", "method", "preset", "seed")  # config keys set by options of their own


def run(args: argparse.Namespace) -> int:
    if args.set_file is not None:
        from moedp.errors import ConfigError
        from moedp.training.resolve import read_set_file

        try:
            args.set = [*read_set_file(args.set_file), *args.set]
        except ConfigError as e:
            raise UsageError(f"--set-file {e}") from None
    if args.resume:
        run_dir = Path(args.resume)
        config = resumed_config(run_dir, args)
        resume = True
    else:
        if not args.out and not args.print_config:
            raise UsageError(
                "--out RUN_DIR is required (or --resume RUN_DIR; --print-config to see the config)"
            )
        run_dir = Path(args.out or ".")
        if args.out and RunFolder(run_dir).config_path.exists():
            raise UsageError(f"--out {run_dir} already holds a run; continue it with --resume {run_dir}")
        config = build_config(args)
        resume = False
    if args.print_config:
        print(config.to_json())
        return 0
    from moedp.atomic import unwritable_reason

    if (reason := unwritable_reason(run_dir / "config.json")) is not None:  # before the data is loaded
        raise CommandError(f"{'--resume' if resume else '--out'} {run_dir}: cannot be written: {reason}")
    from moedp.errors import MoedpError
    from moedp.training.trainer import TrainingInterrupted, train

    try:  # a failed start leaves no run folder behind (it would block --out)
        summary = train(
            config, run_dir, resume=resume, until_step=args.max_train_steps, note_prefix="moedp train: "
        )
    except TrainingInterrupted as e:
        print(
            f"moedp train: {e}; {RunFolder(run_dir).checkpoint('latest')} holds it; continue with: "
            f"moedp train --resume {run_dir}"
        )
        return 128 + e.signal_number
    except MoedpError as e:  # a config, data, checkpoint or training error: one line
        if args.debug:
            raise
        raise CommandError(str(e)) from None
    except OSError as e:  # e.g. the disk filled up while writing metrics.jsonl or summary.json
        if args.debug:
            raise
        raise CommandError(f"{e.filename or run_dir}: {e.strerror or e}") from None
    if summary is not None:  # the main process (accelerate launch runs one per device)
        print(json.dumps(summary, indent=1))
        print(f"wrote the run to {run_dir} (config.json, checkpoints/, metrics.jsonl, summary.json)")
    return 0


def resumed_config(run_dir: Path, args: argparse.Namespace):
    """The run's own config (a --seed or --set may only repeat it)."""
    from moedp.training.config import TrainConfig

    config_path = RunFolder(run_dir).config_path
    if not config_path.is_file():
        raise UsageError(
            f"--resume {run_dir}: no {config_path.name} there; expected a run folder written by moedp train"
        )
    try:
        config = TrainConfig.from_dict(json.loads(config_path.read_text()))
    except (TypeError, ValueError) as e:  # json.JSONDecodeError is a ValueError
        raise CommandError(f"--resume: {config_path}: {e}") from None
    except RecursionError:
        raise CommandError(f"--resume: {config_path}: JSON nested too deeply to be a run config") from None
    _refuse_changes_on_resume(config, args)
    return config


def build_config(args: argparse.Namespace):
    from moedp.commands.checks import check_task
    from moedp.errors import ConfigError
    from moedp.hub import HubError, resolve_dataset
    from moedp.training.resolve import resolve_config

    if args.task is None and args.dataset is None:
        raise UsageError("give --task, --dataset, or --resume RUN")
    if args.task is not None:
        check_task(args.task)
    try:  # sizes the data decides stay at -1: the Trainer reads them from the dataset
        config = resolve_config(
            args.preset,
            args.task,
            args.policy,
            args.set,
            seed=args.seed if args.seed is not None else 0,
            num_demos=args.num_demos,
        )
    except ConfigError as e:
        raise UsageError(f"{e}{_close_keys(str(e))}") from None
    if args.dataset:
        try:  # a local hdf5 or LeRobot folder, or a Hugging Face dataset repo org/name (moedp.hub)
            config.data.dataset = str(resolve_dataset(args.dataset))
        except HubError as e:
            raise UsageError(str(e)) from None
        if not Path(config.data.dataset).exists():
            raise UsageError(
                f"--dataset {args.dataset}: no such file or folder; expected an hdf5 file, a LeRobot v3 "
                "folder or a Hugging Face dataset repo id org/name"
            )
    elif config.data.dataset:  # --set data.dataset=...
        if not Path(config.data.dataset).expanduser().exists():
            raise UsageError(f"--set data.dataset={config.data.dataset}: no such file or folder")
    elif not args.print_config and not (default := Path("data") / f"{args.task}.hdf5").exists():
        raise UsageError(
            f"--task {args.task}: its demos {default} do not exist; collect them (moedp collect --task "
            f"{args.task} --episodes 100 --out {default}) or give --dataset"
        )
    return config


def _close_keys(message: str) -> str:
    """'; did you mean optim.lr?' for an unknown --set key in an apply_overrides message."""
    import difflib

    key = message.partition(":")[0].removeprefix("--set ").strip()
    if "unknown key" not in message or not key:
        return ""
    section, _, leaf = key.rpartition(".")
    aliased = f"{section}.{KEY_ALIASES[leaf]}" if leaf in KEY_ALIASES and section else KEY_ALIASES.get(leaf)
    keys = [*set_keys(leaves_only=True), *OWN_OPTIONS]  # values, not sections
    close = [aliased] if aliased in keys else difflib.get_close_matches(key, keys, n=2, cutoff=0.6)
    return f"; did you mean {' or '.join(close)}?" if close else ""


def _refuse_changes_on_resume(config, args: argparse.Namespace) -> None:
    """A resumed run continues exactly as configured: a --seed or --set that would change it is
    an error (one that repeats the run's own value is fine)."""
    from moedp.training.config import overridden_values

    if args.seed is not None and args.seed != config.seed:
        raise UsageError(
            f"--resume: the run's seed is {config.seed}; --seed {args.seed} would change it "
            "(start a new run with --out to train with another seed)"
        )
    if args.set:
        try:
            changed = overridden_values(config, args.set)
        except (TypeError, ValueError) as e:
            raise UsageError(f"--resume: {e}{_close_keys(str(e))}") from None
        if changed:
            raise UsageError(
                f"--resume: --set would change the run's config ({'; '.join(changed)}); "
                "a resumed run continues as configured (start a new run with --out instead)"
            )
