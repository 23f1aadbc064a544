"""`moedp sweep`: a task x method x seed grid of real training + evaluation runs on Ray Tune
(moedp.sweep): on this machine, or on a Ray cluster when RAY_ADDRESS is set."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from moedp.commands import CommandError, UsageError, conditions, non_negative, positive
from moedp.policy.variants import ABLATIONS, DP, MOE_DP, VARIANTS

DEFAULT_METHODS = [MOE_DP, DP]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Train and evaluate every (task, method, seed) cell as a Ray Tune trial, into ordinary run folders "
        "ROOT/<task>/<method>/seed<k> (moedp report ROOT reads them; eval/final holds each cell's evaluation "
        "of its last weights). Local: one trial per --cpus-per-trial cores of this machine. Cluster: start "
        "Ray with `ray start`, set RAY_ADDRESS, run the same command (ROOT and --data on storage every node "
        "sees). Run the same command again after a kill: finished cells are kept, the others resume where "
        "they stopped; a failed cell is retried --retries times, then recorded in "
        "ROOT/sweeps/<name>/results.json."
    )
    parser.add_argument("--tasks", nargs="+", required=True, help="simulation tasks (moedp tasks)")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=None,
        metavar="METHOD",
        help=f"{', '.join(VARIANTS)} (moedp train --policy), or MoE-DP with auxiliary losses off: "
        + ", ".join(f"{name} ({what})" for name, (_, _, what) in ABLATIONS.items())
        + f"; default: {' '.join(DEFAULT_METHODS)}",
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0], help="training seeds (default 0)")
    parser.add_argument(
        "--root", type=Path, default=Path("runs/sweep"), help="folder of the run folders (default runs/sweep)"
    )
    parser.add_argument(
        "--data",
        type=Path,
        default=Path("data"),
        help="demos as DATA/<task>.hdf5; a missing file is collected first (default data)",
    )
    parser.add_argument(
        "--demos", type=positive(int), default=100, help="demos to collect for a missing file (default 100)"
    )
    parser.add_argument(
        "--preset", default="cpu_lowdim", help="training preset (moedp train --help; default cpu_lowdim)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a training config value in every cell, as moedp train --set",
    )
    parser.add_argument(
        "--max-train-steps",
        type=positive(int),
        help="stop each cell's training after this many optimiser steps",
    )
    parser.add_argument(
        "--episodes", type=positive(int), default=50, help="evaluation episodes per condition (default 50)"
    )
    parser.add_argument(
        "--condition",
        type=conditions,
        default="both",
        help="evaluation conditions, moedp eval's grammar (default both)",
    )
    parser.add_argument(
        "--max-episode-steps", type=positive(int), help="cut evaluation episodes after this many env steps"
    )
    parser.add_argument(
        "--analyze",
        action="store_true",
        help="also run moedp analyze on each MoE-DP run (the report's skill columns, control's skill map)",
    )
    parser.add_argument(
        "--cpus-per-trial",
        type=positive(int),
        default=1,
        help="cores per trial: its torch threads and evaluation env workers (default 1)",
    )
    parser.add_argument(
        "--num-cpus",
        type=positive(int),
        help="cores Ray may use on this machine (default: all); not with RAY_ADDRESS",
    )
    parser.add_argument(
        "--retries", type=non_negative, default=1, help="times a failed trial is started again (default 1)"
    )
    parser.add_argument(
        "--workers", type=positive(int), default=2, help="collection worker processes (default 2)"
    )
    auto = parser.add_argument_group(
        "--auto-moe",
        "instead of a grid, choose one task's MoE settings (num_experts, top_k, load_balance_weight, "
        "entropy_weight) by ASHA on valid/loss: MoE-DP runs in ROOT/auto_moe/<task>/<trial>, the winner's "
        "settings in ROOT/auto_moe/<task>/best.set for `moedp train --set-file`; with --score-top K the K "
        "lowest losses are evaluated in closed loop (--episodes, --condition, --max-episode-steps) and the "
        "best success wins",
    )
    auto.add_argument(
        "--auto-moe", action="store_true", help="search the MoE settings of the one --tasks value"
    )
    auto.add_argument("--samples", type=positive(int), default=16, help="configurations tried (default 16)")
    auto.add_argument(
        "--rung-steps",
        type=positive(int),
        default=1000,
        help="optimiser steps between two ASHA decisions, at least one epoch (default 1000)",
    )
    auto.add_argument(
        "--rungs", type=positive(int), default=4, help="the most rungs a configuration trains (default 4)"
    )
    auto.add_argument(
        "--score-top",
        type=non_negative,
        default=0,
        metavar="K",
        help="evaluate the K configurations with the lowest valid/loss among those trained longest and "
        "choose by closed-loop success (default 0: by valid/loss alone)",
    )


def run(args: argparse.Namespace) -> int:
    from moedp.sweep.grid import RESULTS_FILE, SweepError, SweepSpec

    if args.num_cpus is not None and os.environ.get("RAY_ADDRESS"):
        raise UsageError(
            f"--num-cpus {args.num_cpus}: the cluster at RAY_ADDRESS has its own cores; leave --num-cpus out"
        )
    if args.auto_moe:
        return run_auto_moe(args)
    spec = SweepSpec(
        tasks=args.tasks,
        methods=args.methods or DEFAULT_METHODS,
        seeds=args.seeds,
        root=str(args.root.expanduser().absolute()),
        data=str(args.data.expanduser().absolute()),
        demos=args.demos,
        preset=args.preset,
        sets=args.set,
        max_train_steps=args.max_train_steps,
        episodes=args.episodes,
        conditions=args.condition,
        max_episode_steps=args.max_episode_steps,
        cpus_per_trial=args.cpus_per_trial,
        analyze=args.analyze,
    )
    try:
        spec.check()
    except SweepError as err:
        raise UsageError(str(err)) from None
    from moedp.sweep.tune import run_sweep  # Ray only once the grid is known to be sound

    try:
        rows = run_sweep(
            spec,
            retries=args.retries,
            num_cpus=args.num_cpus,
            collect_workers=args.workers,
            say=lambda line: print(f"moedp sweep: {line}", flush=True),
        )
    except SweepError as err:
        raise CommandError(str(err)) from None
    for r in rows:
        if r["status"] == "done":
            outcome = ", ".join(f"{c} {v:.0%}" for c, v in r["success"].items())
        else:
            outcome = f"FAILED: {r['error']}" if r["status"] == "failed" else "unfinished"
        print(f"  {r['task']:24s} {r['method']:12s} seed{r['seed']}  {outcome}")
    done = sum(r["status"] == "done" for r in rows)
    print(f"{done} of {len(rows)} cells done; results in {spec.experiment_dir / RESULTS_FILE}")
    if done < len(rows):
        print(
            "moedp sweep: run the same command again to retry "
            "the failed cells and continue the unfinished ones"
        )
        return 1
    return 0


def run_auto_moe(args: argparse.Namespace) -> int:
    from moedp.sweep.auto_moe import AutoMoeSpec, Scoring
    from moedp.sweep.grid import SweepError

    for option, given in (
        ("--methods", args.methods),
        ("--max-train-steps", args.max_train_steps),
        ("--analyze", args.analyze),
    ):
        if given:
            raise UsageError(
                f"{option} does not go with --auto-moe (it trains MoE-DP for --rungs x "
                "--rung-steps steps and evaluates only with --score-top)"
            )
    if len(args.tasks) != 1 or len(args.seeds) != 1:
        raise UsageError("--auto-moe searches one task with one seed; give one --tasks and one --seeds value")
    spec = AutoMoeSpec(
        task=args.tasks[0],
        seed=args.seeds[0],
        root=str(args.root.expanduser().absolute()),
        data=str(args.data.expanduser().absolute()),
        samples=args.samples,
        rung_steps=args.rung_steps,
        rungs=args.rungs,
        demos=args.demos,
        preset=args.preset,
        sets=args.set,
        cpus_per_trial=args.cpus_per_trial,
    )
    try:
        spec.check()
    except SweepError as err:
        raise UsageError(str(err)) from None
    try:
        from moedp.sweep.tune import run_auto_moe as search

        scoring = Scoring(
            top=args.score_top,
            episodes=args.episodes,
            conditions=args.condition,
            max_episode_steps=args.max_episode_steps,
            workers=args.cpus_per_trial,
        )
        rows, best = search(
            spec,
            retries=args.retries,
            num_cpus=args.num_cpus,
            collect_workers=args.workers,
            scoring=scoring,
            say=lambda line: print(f"moedp sweep --auto-moe: {line}", flush=True),
        )
    except SweepError as err:
        raise CommandError(str(err)) from None
    for r in rows:
        said = (
            f"valid/loss {r['valid_loss']:.4g} after {r['step']} steps"
            if r.get("valid_loss") is not None
            else r.get("error", "")
        )
        if "success" in r:
            said += "; closed loop " + ", ".join(f"{c} {v:.0%}" for c, v in r["success"].items())
            said += f", purity {r['purity']:.2f}"
        print(f"  {r['status']:16s} {json.dumps(r['config'])}  {said}")
    print(f"results in {spec.experiment_dir / 'results.json'}")
    if best is None:
        print(
            "moedp sweep --auto-moe: no configuration reported a "
            "validation loss; run the same command again to retry"
        )
        return 1
    print(f"wrote {best}: moedp train --task {spec.task} --set-file {best} --out RUN")
    return 0
