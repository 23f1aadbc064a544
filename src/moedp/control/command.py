"""`moedp control`: roll a trained MoE-DP run out under a controller that commands a subtask order.

    moedp control --run runs/NAME --controller oracle|terminal|vlm --order "3,4,1,2" [--episodes 10]
                  [--workers 2] [--checkpoint best] [--condition nominal] [--vlm-url URL --vlm-model M]
                  [--out DIR]

The task's own failure (e.g. pick_two_cubes' "red before green") is switched off for these
rollouts (make_env task_failure=False); an episode succeeds when the task reaches its goal and
its subtasks were first done in the commanded order. Output in DIR (default
RUN/control/<controller>-<order>[-masked]): eval.json + routing.npz as `moedp eval` writes them, and
control.json:

    {"controller", "order": [names], "expert_choice", "run", "checkpoint", "skill_map": {source, checkpoint},
     "summary": {"episodes", "successes", "success_rate", "task_successes", "fallbacks": {kind: n}},
     "episodes": [{"index", "condition", "seed", "commanded_order", "completion_order", "success",
                   "task_success", "failure", "steps", "subtask_done_steps", "fallbacks", "forced_calls",
                   "queries", "commands": [{"step", "subtask_index", "command"}]}],
     and for vlm: "vlm": {settings without the key}, "knowledge": {source, ...}, "vlm_errors": [...]}
"""

from __future__ import annotations

import argparse
import json
import logging
from collections import Counter
from pathlib import Path

from moedp.control.order import EXPERT_CHOICES, ControlError, completion_order, followed_order, parse_order

CONTROLLERS = ("oracle", "terminal", "vlm")
CONTROL_FILE = "control.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from moedp.run_folder import CHECKPOINT_NAMES as CHECKPOINTS
    from moedp.commands import positive

    parser.add_argument("--run", type=Path, required=True, help="MoE-DP run folder written by `moedp train`")
    parser.add_argument("--controller", choices=CONTROLLERS, required=True,
                        help="oracle (reads the simulator's subtask state), terminal (you type), vlm")
    parser.add_argument("--order", required=True,
                        help='commanded subtask order, every subtask once: 1-based numbers ("3,4,1,2"), '
                             'subtask names, or object names ("red_cube,green_cube")')
    parser.add_argument("--episodes", type=positive(int), default=10, help="episodes (default 10, as in the paper's Table 3)")
    parser.add_argument("--workers", type=positive(int), default=2, help="env worker processes (default 2; terminal uses 1)")
    parser.add_argument("--checkpoint", choices=CHECKPOINTS, default=None,
                        help="which checkpoint (default: best if the run has one, else latest)")
    parser.add_argument("--condition", default="nominal", help="nominal (default) or disturbed:<object>")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (episode k: the same scene as `moedp eval`)")
    parser.add_argument("--max-steps", type=positive(int), default=None, help="cut episodes after this many env steps")
    parser.add_argument("--sampler", choices=("ddpm", "ddim"), default=None, help="default: the run's eval.sampler")
    parser.add_argument("--steps", type=positive(int), default=None, help="denoising steps (default: the run's, else the sampler's)")
    parser.add_argument("--video-dir", type=Path, default=None, help="write mp4s of the first --videos episodes here")
    parser.add_argument("--videos", type=int, default=2, help="videos with --video-dir (default 2)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default RUN/control/<controller>-<order>[-masked])")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier result in that folder")
    parser.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    parser.add_argument("--threads", type=positive(int), default=1, help="torch threads (default 1)")
    parser.add_argument("--expert-choice", choices=EXPERT_CHOICES, default="shares",
                        help="how a subtask becomes experts: shares (the skill map's experts, weighted by share; "
                             "default) or masked (the router chooses among the skill map's experts only)")
    terminal = parser.add_argument_group("terminal controller")
    terminal.add_argument("--frame", type=Path, default=None, help="PNG of the camera view (default OUT/frame.png)")
    vlm = parser.add_argument_group("vlm controller (an OpenAI-compatible chat-completions server)")
    vlm.add_argument("--vlm-url", default=None, help="base URL, e.g. http://127.0.0.1:8000/v1 (env MOEDP_VLM_URL)")
    vlm.add_argument("--vlm-model", default=None, help="model name (env MOEDP_VLM_MODEL)")
    vlm.add_argument("--vlm-api-key", default=None, help="API key (env MOEDP_VLM_API_KEY; prefer the env var)")
    vlm.add_argument("--vlm-every", type=positive(int), default=5, help="policy calls between queries (default 5)")
    vlm.add_argument("--vlm-timeout", type=positive(float), default=30.0, help="seconds to wait for an answer (default 30)")
    vlm.add_argument("--vlm-size", type=positive(int), default=256, help="pixels of the frames sent (default 256)")
    vlm.add_argument("--vlm-demo-frames", type=positive(int), default=2, help="stage 1: demo frames per subtask (default 2)")
    vlm.add_argument("--vlm-refresh", action="store_true", help="stage 1: rebuild RUN/vlm_knowledge.json")


def run(args: argparse.Namespace) -> int:
    from moedp.analysis.runs import AnalysisError
    from moedp.run_folder import RunFolderError
    from moedp.run_folder.skill_map import SkillMapError
    from moedp.evaluate import EvalError
    from moedp.policy.checkpoint import CheckpointError

    try:
        return _run(args)
    except (ControlError, AnalysisError, RunFolderError, SkillMapError, EvalError, CheckpointError) as err:
        print(f"moedp control: error: {err}")
        return 1


def _run(args: argparse.Namespace) -> int:
    import torch

    from moedp.analysis.runs import load_run_policy
    from moedp.analysis.skills import load_or_build_skill_map
    from moedp.run_folder import read_run_config
    from moedp.run_folder.skill_map import SKILL_MAP_FILE
    from moedp.atomic import refuse_existing
    from moedp.evaluate import evaluate, format_summary

    if args.episodes < 1:
        raise ControlError(f"--episodes must be >= 1, got {args.episodes}")
    if args.controller == "terminal":
        args.workers = 1  # one person watches one rollout
    run_config = read_run_config(args.run)
    task = run_config.get("task")
    if not task:
        raise ControlError(f"{args.run / 'config.json'}: no 'task' key; cannot tell which task to run")
    torch.set_num_threads(args.threads)
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    policy, checkpoint = load_run_policy(args.run, args.checkpoint, device)
    skills = load_or_build_skill_map(args.run, checkpoint)
    if skills.task not in (None, task) or skills.num_experts != policy.config.moe.num_experts:
        raise ControlError(f"{args.run / SKILL_MAP_FILE}: made for task {skills.task!r} with {skills.num_experts} "
                           f"experts, but the run is {task!r} with {policy.config.moe.num_experts}; rebuild it")
    order = parse_order(args.order, skills.subtask_names)
    name = f"{args.controller}-{'-'.join(str(i + 1) for i in order)}"
    out = args.out or args.run / "control" / (name if args.expert_choice == "shares" else f"{name}-{args.expert_choice}")
    refuse_existing(out / CONTROL_FILE, args.overwrite, ControlError, "--out DIR")
    report: dict = {"controller": args.controller, "order": [skills.subtask_names[i] for i in order],
                    "expert_choice": args.expert_choice, "run": str(args.run), "checkpoint": checkpoint,
                    "skill_map": {"source": skills.source, "checkpoint": skills.checkpoint}}
    controller = _controller(args, policy, skills, order, out, task, report)
    eval_settings = run_config.get("eval") or {}
    result = evaluate(policy, task, episodes=args.episodes, conditions=[args.condition], workers=args.workers,
                      sampler=args.sampler or eval_settings.get("sampler"),
                      num_inference_steps=args.steps or (None if args.sampler else eval_settings.get("num_inference_steps")),
                      seed=args.seed, video_dir=args.video_dir, videos_per_condition=args.videos,
                      max_steps=args.max_steps, controller=controller, task_failure=False,
                      progress=args.controller != "terminal")  # a progress bar would garble the person's view
    result.save(out)
    skills.save(out / SKILL_MAP_FILE)  # the map these rollouts were steered with
    report |= control_report(result.episodes, report["order"], controller)
    _write_json(out / CONTROL_FILE, report)
    print(format_summary(result))
    s = report["summary"]
    fallbacks = ", ".join(f"{k} {v}" for k, v in s["fallbacks"].items()) or "none"
    print(f"{args.controller} control, order {' -> '.join(report['order'])}: {s['successes']}/{s['episodes']} "
          f"in the commanded order (task goal reached: {s['task_successes']}); fallbacks to the router: {fallbacks}")
    print(f"wrote {out / CONTROL_FILE}, {out / 'eval.json'} and {out / 'routing.npz'}")
    return 0


def _controller(args, policy, skills, order, out: Path, task: str, report: dict):
    max_experts = policy.config.moe.top_k
    choice = {"expert_choice": args.expert_choice, "policy": policy}
    if args.controller == "oracle":
        from moedp.control.oracle import OracleController

        return OracleController(skills, order, max_experts, **choice)
    if args.controller == "terminal":
        from moedp.control.terminal import TerminalController

        return TerminalController(skills, order, max_experts, frame_path=args.frame or out / "frame.png", **choice)
    from moedp.analysis.demos import run_dataset
    from moedp.control import vlm

    if args.vlm_demo_frames < 1:
        raise ControlError(f"--vlm-demo-frames must be >= 1, got {args.vlm_demo_frames}")
    logging.getLogger(vlm.__name__).addHandler(logging.StreamHandler())  # failures show on stderr
    settings = vlm.VLMSettings.resolve(args.vlm_url, args.vlm_model, args.vlm_api_key, timeout_s=args.vlm_timeout,
                                       every=args.vlm_every, size=args.vlm_size)
    client = vlm.ChatClient(settings)
    dataset, key_map, _ = run_dataset(args.run)
    knowledge, provenance = vlm.load_or_summarise(args.run, client, policy, task, skills, dataset, key_map,
                                                  args.vlm_demo_frames, refresh=args.vlm_refresh)
    report |= {"vlm": vlm.settings_json(settings), "knowledge": provenance}
    controller = vlm.VLMController(skills, order, max_experts, client, knowledge, **choice)
    report["vlm_errors"] = controller.errors  # filled during the rollouts
    return controller


def control_report(episodes: list[dict], order: list[str], controller) -> dict:
    """Per-episode judgement against the commanded order, and totals."""
    records = []
    for e in episodes:
        log = controller.logs.get(e["index"])
        records.append({
            "index": e["index"], "condition": e["condition"], "seed": e["seed"],
            "commanded_order": order, "completion_order": completion_order(e["subtask_done_steps"], order),
            "success": followed_order(e, order), "task_success": e["success"], "failure": e["failure"],
            "steps": e["steps"], "subtask_done_steps": e["subtask_done_steps"],
            **(log.to_json() if log else {"fallbacks": {}, "forced_calls": 0, "queries": 0, "commands": []}),
        })
    fallbacks = sum((Counter(r["fallbacks"]) for r in records), Counter())
    successes = sum(r["success"] for r in records)
    summary = {"episodes": len(records), "successes": successes, "success_rate": successes / max(len(records), 1),
               "task_successes": sum(r["task_success"] for r in records), "fallbacks": dict(fallbacks)}
    return {"summary": summary, "episodes": records}


def _write_json(path: Path, data: dict) -> None:
    from moedp.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n")
