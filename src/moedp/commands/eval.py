"""`moedp eval`: evaluate a trained run in simulation, nominal and disturbed (moedp.evaluation.loop)."""

from __future__ import annotations

import argparse
from pathlib import Path

from moedp.commands import (
    CHECKPOINT_DEFAULT,
    CHECKPOINT_HELP,
    RUN_HELP,
    add_max_episode_steps,
    add_sampling_options,
    conditions,
    non_negative,
    positive,
)
from moedp.evaluation.conditions import CONDITIONS_HELP
from moedp.policy.precision import PRECISION_HELP, PRECISIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help=RUN_HELP)
    parser.add_argument("--checkpoint", default=None, help=CHECKPOINT_HELP + CHECKPOINT_DEFAULT)
    parser.add_argument(
        "--episodes",
        type=positive(int),
        default=None,
        help="episodes per condition (default: the run's eval.episodes, else 50)",
    )
    parser.add_argument(
        "--condition",
        type=conditions,
        default=None,
        help=CONDITIONS_HELP + " (default: the run's eval.conditions, else both)",
    )
    parser.add_argument(
        "--workers",
        type=positive(int),
        default=None,
        help="env worker processes (default: the run's eval.workers, else 2)",
    )
    add_sampling_options(parser)
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="evaluation seed; episode k gets the same scene in every condition, and "
        "(DDIM) the same diffusion noise whatever --workers",
    )
    add_max_episode_steps(parser, "cut episodes after this many env steps (default: task horizon)")
    parser.add_argument(
        "--video-dir",
        type=Path,
        default=None,
        help="write mp4s of the first --videos episodes per condition here",
    )
    parser.add_argument(
        "--videos", type=non_negative, default=None, help="videos per condition with --video-dir (default 2)"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="output folder (default: RUN/eval/<checkpoint>-<condition>)"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an earlier evaluation in that folder"
    )
    parser.add_argument(
        "--device", default=None, help="torch device for the policy (default: cuda if available, else cpu)"
    )
    parser.add_argument(
        "--threads",
        type=positive(int),
        default=1,
        help="torch threads for the policy (default 1: small nets, busy CPUs)",
    )
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help=PRECISION_HELP)
    parser.add_argument(
        "--n-action-steps",
        type=positive(int),
        default=None,
        metavar="TA",
        help="execute TA actions of each predicted chunk instead of the run's (at most horizon - "
        "n_obs_steps + 1; results then default to RUN/inference/ta<TA>-..., outside RUN/eval)",
    )


def run(args: argparse.Namespace) -> int:
    from moedp.commands.checks import (
        check_conditions,
        check_device_spelling,
        check_out,
        check_run,
        chunk_shape,
        device_problem,
    )
    from moedp.evaluation.records import EVAL_FILE, ROUTING_FILE

    # every option and file checked before torch, the policy or the simulator loads
    checked = check_run(args.run, args.checkpoint)
    conditions = args.condition or (checked.config.get("eval") or {}).get("conditions", "both")
    check_conditions(checked.task, conditions)
    if args.n_action_steps is not None:
        from moedp.policy.prefetch import actions_ahead

        top = actions_ahead(chunk_shape(checked.config))
        if args.n_action_steps > top:
            from moedp.commands import UsageError

            raise UsageError(
                f"--n-action-steps: at most {top} for this run (horizon - n_obs_steps + 1), "
                f"got {args.n_action_steps}"
            )
    out = (
        args.out
        if args.out is not None
        else checked.run.eval_dir(checked.checkpoint, conditions, args.n_action_steps)
    )
    check_out(out / EVAL_FILE, args.overwrite, "--out", "--out DIR")
    if args.video_dir is not None:
        check_out(args.video_dir, True, "--video-dir")
    check_device_spelling(args.device)
    checked.say_note()

    import torch

    from moedp.commands import CommandError, UsageError
    from moedp.evaluation.conditions import ConditionError
    from moedp.evaluation.loop import EvalError, evaluate_run, format_summary
    from moedp.policy.checkpoint import CheckpointError
    from moedp.policy.precision import default_device, resolve_precision
    from moedp.run_folder import RunFolderError

    torch.set_num_threads(args.threads)
    device = args.device or default_device()
    if (problem := device_problem(device)) is not None:
        raise UsageError(problem)
    precision, note = resolve_precision(args.precision, device, purpose="inference")
    if args.precision == "auto":
        print(f"moedp eval: {note}")
    try:
        result, out = evaluate_run(
            args.run,
            checkpoint=str(checked.policy_dir),
            episodes=args.episodes,
            conditions=conditions,
            workers=args.workers,
            sampler=args.sampler,
            num_inference_steps=args.num_inference_steps,
            seed=args.seed,
            max_episode_steps=args.max_episode_steps,
            video_dir=args.video_dir,
            videos=args.videos,
            out=out,
            overwrite=args.overwrite,
            device=device,
            precision=precision,
            n_action_steps=args.n_action_steps,
        )
    except (EvalError, ConditionError, CheckpointError, RunFolderError) as err:
        raise CommandError(str(err)) from None
    print(format_summary(result))
    videos = [e["video"] for e in result.episodes if e.get("video")]
    print(
        f"wrote {out / EVAL_FILE} and {out / ROUTING_FILE}"
        + (f"; {len(videos)} videos in {args.video_dir}" if videos else "")
    )
    return 0
