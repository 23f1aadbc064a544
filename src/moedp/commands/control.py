"""`moedp control`: roll a run out with its experts commanded by an oracle, a person or a VLM
(moedp.control.rollout; controllers: moedp.control.registry)."""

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
from moedp.control.order import CONTEXTS, EXPERT_CHOICES
from moedp.control.registry import CONTROLLERS
from moedp.evaluation.conditions import CONDITIONS_HELP
from moedp.policy.precision import PRECISION_HELP, PRECISIONS
from moedp.run_folder import CONTROL_FILE

# the controller-specific options, handed to the controller's build() as ControllerSetup.options
CONTROLLER_OPTIONS = (
    "frame",
    "vlm_url",
    "vlm_model",
    "vlm_api_key",
    "vlm_every",
    "vlm_timeout",
    "vlm_size",
    "vlm_demo_frames",
    "vlm_refresh",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="MoE-DP " + RUN_HELP)
    parser.add_argument(
        "--controller",
        choices=CONTROLLERS,
        required=True,
        help="oracle (reads the simulator's subtask state), terminal (you type), vlm",
    )
    parser.add_argument(
        "--order",
        required=True,
        help='commanded subtask order, every subtask once: 1-based numbers ("3,4,1,2"), '
        'subtask names, or object names ("red_cube,green_cube")',
    )
    parser.add_argument(
        "--episodes", type=positive(int), default=10, help="episodes (default 10, as in the paper's Table 3)"
    )
    parser.add_argument(
        "--workers", type=positive(int), default=2, help="env worker processes (default 2; terminal uses 1)"
    )
    parser.add_argument("--checkpoint", default=None, help=CHECKPOINT_HELP + CHECKPOINT_DEFAULT)
    parser.add_argument(
        "--condition", type=conditions, default="nominal", help=CONDITIONS_HELP + " (default nominal)"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="evaluation seed (episode k: the same scene as `moedp eval`)"
    )
    add_max_episode_steps(parser, "cut episodes after this many env steps")
    add_sampling_options(parser)
    parser.add_argument(
        "--video-dir", type=Path, default=None, help="write mp4s of the first --videos episodes here"
    )
    parser.add_argument("--videos", type=non_negative, default=2, help="videos with --video-dir (default 2)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default RUN/control/<controller>-<order>[-<expert choice>][-demo-context])",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier result in that folder")
    parser.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    parser.add_argument("--threads", type=positive(int), default=1, help="torch threads (default 1)")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help=PRECISION_HELP)
    parser.add_argument(
        "--expert-choice",
        choices=EXPERT_CHOICES,
        default="shares",
        help="how a subtask becomes experts: shares (the skill map's experts, weighted by share; "
        "default), masked (the router chooses among the skill map's experts only) or "
        "masked_top1 (only the router's best of them, weight 1)",
    )
    parser.add_argument(
        "--context",
        choices=CONTEXTS,
        default="real",
        help="what the policy sees during a commanded subtask: real (the observation; default) or "
        "demo (objects whose subtasks are in a state the subtask's demos never had are shown "
        "as in its nearest demo step; docs/control.md)",
    )
    terminal = parser.add_argument_group("terminal controller")
    terminal.add_argument(
        "--frame", type=Path, default=None, help="PNG of the camera view (default OUT/frame.png)"
    )
    vlm = parser.add_argument_group("vlm controller (an OpenAI-compatible chat-completions server)")
    vlm.add_argument(
        "--vlm-url", default=None, help="base URL, e.g. http://127.0.0.1:8000/v1 (env MOEDP_VLM_URL)"
    )
    vlm.add_argument("--vlm-model", default=None, help="model name (env MOEDP_VLM_MODEL)")
    vlm.add_argument(
        "--vlm-api-key", default=None, help="API key (env MOEDP_VLM_API_KEY; prefer the env var)"
    )
    vlm.add_argument(
        "--vlm-every", type=positive(int), default=5, help="policy calls between queries (default 5)"
    )
    vlm.add_argument(
        "--vlm-timeout", type=positive(float), default=30.0, help="seconds to wait for an answer (default 30)"
    )
    vlm.add_argument(
        "--vlm-size", type=positive(int), default=256, help="pixels of the frames sent (default 256)"
    )
    vlm.add_argument(
        "--vlm-demo-frames",
        type=positive(int),
        default=2,
        help="stage 1: demo frames per subtask (default 2)",
    )
    vlm.add_argument("--vlm-refresh", action="store_true", help="stage 1: rebuild RUN/vlm_knowledge.json")


def run(args: argparse.Namespace) -> int:
    from moedp.commands import UsageError
    from moedp.commands.checks import check_conditions, check_device_spelling, check_out, check_run
    from moedp.commands.task_index import task_facts
    from moedp.control.order import ControlError, parse_order
    from moedp.run_folder import is_moe_run

    # every option and file checked before torch, the policy or the simulator loads
    checked = check_run(args.run, args.checkpoint)
    if not is_moe_run(checked.config):
        raise UsageError(
            f"--run {args.run}: a {checked.config.get('method', 'dp')} run has no experts to command; "
            "moedp control needs an MoE-DP run"
        )
    check_conditions(checked.task, args.condition)
    try:
        parse_order(args.order, task_facts(checked.task)[0])
    except ControlError as err:
        raise UsageError(str(err)) from None
    if args.out is not None:
        check_out(args.out / CONTROL_FILE, args.overwrite, "--out", "--out DIR")
    for option, folder in (("--video-dir", args.video_dir), ("--frame", args.frame)):
        if folder is not None:
            check_out(folder, True, option)
    check_device_spelling(args.device)  # the checkpoint's note comes from run_control, which records its name

    import torch

    from moedp.analysis import AnalysisError
    from moedp.commands import CommandError
    from moedp.control.rollout import run_control
    from moedp.evaluation.conditions import ConditionError
    from moedp.evaluation.loop import EvalError, format_summary
    from moedp.evaluation.records import EVAL_FILE, ROUTING_FILE
    from moedp.policy.checkpoint import CheckpointError
    from moedp.policy.precision import default_device
    from moedp.run_folder import RunFolderError
    from moedp.skills.skill_map import SkillMapError

    torch.set_num_threads(args.threads)
    try:
        done = run_control(
            args.run,
            args.controller,
            args.order,
            episodes=args.episodes,
            workers=args.workers,
            checkpoint=args.checkpoint,
            conditions=args.condition,
            seed=args.seed,
            max_episode_steps=args.max_episode_steps,
            sampler=args.sampler,
            num_inference_steps=args.num_inference_steps,
            video_dir=args.video_dir,
            videos=args.videos,
            out=args.out,
            overwrite=args.overwrite,
            device=args.device or default_device(),
            expert_choice=args.expert_choice,
            context=args.context,
            options={k: getattr(args, k) for k in CONTROLLER_OPTIONS},
            precision=args.precision,
        )
    except (
        ControlError,
        AnalysisError,
        RunFolderError,
        ConditionError,
        SkillMapError,
        EvalError,
        CheckpointError,
    ) as err:
        raise CommandError(str(err)) from None
    report = done.report
    print(format_summary(done.result))
    s = report["summary"]
    fallbacks = ", ".join(f"{k} {v}" for k, v in s["fallbacks"].items()) or "none"
    print(
        f"{args.controller} control, order {' -> '.join(report['order'])}: {s['successes']}/{s['episodes']} "
        f"in the commanded order (task goal reached: {s['task_successes']}); fallbacks to the router: "
        f"{fallbacks}"
    )
    videos = [e["video"] for e in done.result.episodes if e.get("video")]
    print(
        f"wrote {done.out / CONTROL_FILE}, {done.out / EVAL_FILE} and {done.out / ROUTING_FILE}"
        + (f"; {len(videos)} videos in {args.video_dir}" if videos else "")
    )
    return 0
