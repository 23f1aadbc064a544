"""`moedp train`: train DP or MoE-DP on demonstrations (moedp.training.trainer)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from moedp.commands import deprecated_alias, positive
from moedp.run_folder import RunFolder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from moedp.training.config import METHODS
    from moedp.training.presets import PRESETS

    parser.add_argument("--task", help="simulation task (moedp tasks); its demos default to data/<task>.hdf5")
    parser.add_argument("--dataset", help="hdf5 demonstrations (ours, robomimic or MimicGen layout)")
    parser.add_argument("--policy", choices=METHODS, default="moe_dp", help="moe_dp (default); dp; dp_mlp: DP with a dense MLP of MoE-DP's active compute; "
                             "dp_mlp_wide: of its total parameters")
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
    import shutil

    if args.set_file is not None:
        args.set = [*read_set_file(args.set_file), *args.set]
    from moedp.atomic import unwritable_reason
    from moedp.training.config import TrainConfig
    from moedp.data.hdf5 import DatasetError
    from moedp.policy.checkpoint import CheckpointError
    from moedp.training.trainer import Trainer, TrainingInterrupted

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
    fresh_dir = not resume and not run_dir.exists()
    try:
        try:
            trainer = Trainer(config, run_dir, resume=resume)
        except BaseException:  # a failed start leaves no run folder behind (it would block --out)
            if fresh_dir:
                shutil.rmtree(run_dir, ignore_errors=True)
            raise
        summary = trainer.fit(until_step=args.max_train_steps)
    except TrainingInterrupted as e:
        print(f"moedp train: {e}; {RunFolder(run_dir).checkpoint('latest')} holds it; continue with: "
              f"moedp train --resume {run_dir}")
        return 128 + e.signal_number
    except (DatasetError, CheckpointError) as e:
        if args.debug:
            raise
        raise SystemExit(f"moedp train: {e}") from None
    except OSError as e:  # e.g. the disk filled up while writing metrics.jsonl or summary.json
        if args.debug:
            raise
        raise SystemExit(f"moedp train: {e.filename or run_dir}: {e.strerror or e}") from None
    if trainer.is_main:
        print(json.dumps(summary, indent=1))
    return 0


def read_set_file(path: Path) -> list[str]:
    """The KEY=VALUE lines of a --set-file; blank lines and '#' comments skipped."""
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise SystemExit(f"moedp train: --set-file {path}: {err.strerror}") from None
    sets = [line.strip() for line in lines if line.strip() and not line.lstrip().startswith("#")]
    for line in sets:
        if "=" not in line:
            raise SystemExit(f"moedp train: --set-file {path}: expected KEY=VALUE lines, got {line!r}")
    return sets


def build_config(args: argparse.Namespace):
    from moedp.hub import HubError, resolve_dataset
    from moedp.training.config import INFER_FROM_DATA, TrainConfig, apply_overrides
    from moedp.training.presets import make_preset

    if args.task is None and args.dataset is None:
        raise SystemExit("moedp train: give --task, --dataset, or --resume RUN")
    config = make_preset(args.preset, args.task, args.policy)
    config.seed = args.seed if args.seed is not None else 0
    try:  # a local hdf5 or LeRobot folder as before, or a Hugging Face dataset repo org/name (moedp.hub)
        config.data.dataset = str(resolve_dataset(args.dataset)) if args.dataset else None
    except HubError as e:
        raise SystemExit(f"moedp train: {e}") from None
    if args.num_demos is not None:
        config.data.num_demos = args.num_demos
    try:
        values = apply_overrides(config.to_dict(), args.set)
        if not any(a.partition("=")[0] == "policy.action_dim" for a in args.set):
            values["policy"]["action_dim"] = INFER_FROM_DATA  # read from the data by the Trainer
        return TrainConfig.from_dict(values)
    except (TypeError, ValueError) as e:
        raise SystemExit(f"moedp train: {e}") from None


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
