"""`moedp eval`: evaluate a trained run in simulation, nominal and disturbed (moedp.evaluation.loop)."""

from __future__ import annotations

import argparse
from pathlib import Path

from moedp.commands import conditions, deprecated_alias, positive
from moedp.evaluation.conditions import CONDITIONS_HELP
from moedp.policy.precision import PRECISION_HELP, PRECISIONS
from moedp.run_folder import CHECKPOINT_HELP


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", type=Path, required=True, help="run folder written by `moedp train` (runs/NAME)")
    parser.add_argument("--checkpoint", default=None, help=CHECKPOINT_HELP)
    parser.add_argument("--episodes", type=positive(int), default=None, help="episodes per condition (default: the run's eval.episodes, else 50)")
    parser.add_argument("--condition", type=conditions, default=None,
                        help=CONDITIONS_HELP + " (default: the run's eval.conditions, else both)")
    parser.add_argument("--workers", type=positive(int), default=None, help="env worker processes (default: the run's eval.workers, else 2)")
    parser.add_argument("--sampler", choices=("ddpm", "ddim"), default=None, help="default: the run's eval.sampler")
    inference_steps = parser.add_argument("--num-inference-steps", type=positive(int), default=None,
                                          help="denoising steps (default: the run's, else the sampler's)")
    deprecated_alias(parser, "--steps", inference_steps)
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed; episode k gets the same scene in every condition, and "
                        "(DDIM) the same diffusion noise whatever --workers")
    max_episode_steps = parser.add_argument("--max-episode-steps", type=positive(int), default=None,
                                            help="cut episodes after this many env steps (default: task horizon)")
    deprecated_alias(parser, "--max-steps", max_episode_steps)
    parser.add_argument("--video-dir", type=Path, default=None, help="write mp4s of the first --videos episodes per condition here")
    parser.add_argument("--videos", type=int, default=None, help="videos per condition with --video-dir (default 2)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: RUN/eval/<checkpoint>-<condition>)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier evaluation in that folder")
    parser.add_argument("--device", default=None, help="torch device for the policy (default: cuda if available, else cpu)")
    parser.add_argument("--threads", type=positive(int), default=1, help="torch threads for the policy (default 1: small nets, busy CPUs)")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help=PRECISION_HELP)


def run(args: argparse.Namespace) -> int:
    import torch

    from moedp.evaluation.conditions import ConditionError
    from moedp.evaluation.loop import EvalError, evaluate_run, format_summary
    from moedp.evaluation.records import ROUTING_FILE
    from moedp.policy.checkpoint import CheckpointError
    from moedp.policy.precision import resolve_precision
    from moedp.run_folder import RunFolderError

    torch.set_num_threads(args.threads)
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    precision, note = resolve_precision(args.precision, device, purpose="inference")
    if args.precision == "auto":
        print(f"moedp eval: {note}")
    try:
        result, out = evaluate_run(args.run, checkpoint=args.checkpoint, episodes=args.episodes, conditions=args.condition,
                                   workers=args.workers, sampler=args.sampler, num_inference_steps=args.num_inference_steps,
                                   seed=args.seed, max_episode_steps=args.max_episode_steps, video_dir=args.video_dir,
                                   videos=args.videos, out=args.out, overwrite=args.overwrite,
                                   device=device, precision=precision)
    except (EvalError, ConditionError, CheckpointError, RunFolderError) as err:
        print(f"moedp eval: error: {err}")
        return 1
    print(format_summary(result))
    print(f"wrote {out / 'eval.json'} and {out / ROUTING_FILE}")
    return 0
