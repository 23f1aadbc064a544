"""`moedp train`: train DP or MoE-DP on demonstrations (moedp.training.trainer)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from moedp.commands import deprecated_alias, positive
from moedp.run_folder import RunFolder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from moedp.policy.variants import MOE_DP, VARIANTS, variants_help
    from moedp.training.presets import PRESETS

    parser.add_argument("--task", help="simulation task (moedp tasks); its demos default to data/<task>.hdf5")
    parser.add_argument("--dataset", help="hdf5 demonstrations (ours, robomimic or MimicGen layout)")
    parser.add_argument("--policy", choices=list(VARIANTS), default=MOE_DP, help=variants_help())
    parser.add_argument("--preset", choices=sorted(PRESETS), default="cpu_lowdim")
    parser.add_argument("--out", help="run folder to create, e.g. runs/table_cleanup_moe")
    parser.add_argument("--seed", type=int, default=None, help="default 0 (a resumed run keeps its own)")
    parser.add_argument("--num-demos", type=positive(int), help="train on the first N demos of the file")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set optim.lr=3e-4 --set policy.moe.top_k=1")
    parser.add_argument("--set-file", type=Path, metavar="FILE",
                        help="KEY=VALUE lines applied before --set ('#' starts a comment), e.g. the best.set of "
                             "moedp sweep --auto-moe")
    parser.add_argument("--resume", metavar="RUN", help="continue the run in this folder from its last checkpoint")
    max_train_steps = parser.add_argument("--max-train-steps", type=positive(int),
                                          help="stop (with a checkpoint) after this many optimiser steps in total")
    deprecated_alias(parser, "--max-steps", max_train_steps)
    parser.add_argument("--debug", action="store_true", help="show the traceback of a dataset or checkpoint error")


def run(args: argparse.Namespace) -> int:
    if args.set_file is not None:
        from moedp.errors import ConfigError
        from moedp.training.resolve import read_set_file

        try:
            args.set = [*read_set_file(args.set_file), *args.set]
        except ConfigError as e:
            raise SystemExit(f"moedp train: --set-file {e}") from None
    from moedp.atomic import unwritable_reason
    from moedp.errors import MoedpError
    from moedp.training.config import TrainConfig
    from moedp.training.trainer import TrainingInterrupted, train

    if args.resume:
        run_dir = Path(args.resume)
        config_path = RunFolder(run_dir).config_path
        if not config_path.is_file():
            raise SystemExit(f"moedp train --resume: {config_path} not found; is {run_dir} a run folder?")
        try:
            config = TrainConfig.from_dict(json.loads(config_path.read_text()))
        except (TypeError, ValueError) as e:  # json.JSONDecodeError is a ValueError
            raise SystemExit(f"moedp train --resume: {config_path}: {e}") from None
        except RecursionError:
            raise SystemExit(f"moedp train --resume: {config_path}: JSON nested too deeply to be a run config") from None
        _refuse_changes_on_resume(config, args)
        resume = True
    else:
        if not args.out:
            raise SystemExit("moedp train: --out RUN_DIR is required (or --resume RUN_DIR)")
        run_dir = Path(args.out)
        if RunFolder(run_dir).config_path.exists():
            raise SystemExit(f"moedp train: {run_dir} already holds a run; continue it with --resume {run_dir}")
        config = build_config(args)
        resume = False
    if (reason := unwritable_reason(run_dir / "config.json")) is not None:  # before the data is loaded
        raise SystemExit(f"moedp train: {'--resume' if resume else '--out'} {run_dir}: cannot be written: {reason}")
    try:  # a failed start leaves no run folder behind (it would block --out)
        summary = train(config, run_dir, resume=resume, until_step=args.max_train_steps)
    except TrainingInterrupted as e:
        print(f"moedp train: {e}; {RunFolder(run_dir).checkpoint('latest')} holds it; continue with: "
              f"moedp train --resume {run_dir}")
        return 128 + e.signal_number
    except MoedpError as e:  # a config, data, checkpoint or training error: one line
        if args.debug:
            raise
        raise SystemExit(f"moedp train: {e}") from None
    except OSError as e:  # e.g. the disk filled up while writing metrics.jsonl or summary.json
        if args.debug:
            raise
        raise SystemExit(f"moedp train: {e.filename or run_dir}: {e.strerror or e}") from None
    if summary is not None:  # the main process (accelerate launch runs one per device)
        print(json.dumps(summary, indent=1))
    return 0


def build_config(args: argparse.Namespace):
    from moedp.errors import ConfigError
    from moedp.hub import HubError, resolve_dataset
    from moedp.training.resolve import resolve_config

    if args.task is None and args.dataset is None:
        raise SystemExit("moedp train: give --task, --dataset, or --resume RUN")
    try:  # sizes the data decides stay at -1: the Trainer reads them from the dataset
        config = resolve_config(args.preset, args.task, args.policy, args.set,
                                seed=args.seed if args.seed is not None else 0, num_demos=args.num_demos)
    except ConfigError as e:
        raise SystemExit(f"moedp train: {e}") from None
    try:  # a local hdf5 or LeRobot folder as before, or a Hugging Face dataset repo org/name (moedp.hub)
        if args.dataset:
            config.data.dataset = str(resolve_dataset(args.dataset))
    except HubError as e:
        raise SystemExit(f"moedp train: {e}") from None
    return config


def _refuse_changes_on_resume(config, args: argparse.Namespace) -> None:
    """A resumed run continues exactly as configured: a --seed or --set that would change it is
    an error (one that repeats the run's own value is fine)."""
    from moedp.training.config import apply_overrides, config_differences

    if args.seed is not None and args.seed != config.seed:
        raise SystemExit(f"moedp train --resume: the run's seed is {config.seed}; --seed {args.seed} would change it "
                         "(start a new run with --out to train with another seed)")
    if args.set:
        before = json.loads(config.to_json())  # as config.json holds it (lists, not tuples)
        try:
            after = apply_overrides(json.loads(config.to_json()), args.set)
        except (TypeError, ValueError) as e:
            raise SystemExit(f"moedp train --resume: {e}") from None
        changed = [f"{k}: {b!r} -> {a!r}" for k, b, a in config_differences(before, after)]
        if changed:
            raise SystemExit(f"moedp train --resume: --set would change the run's config ({'; '.join(changed)}); "
                             "a resumed run continues as configured (start a new run with --out instead)")
