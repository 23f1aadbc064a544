"""Controlled rollouts (`moedp control`): a trained MoE-DP run under a controller that commands a
subtask order.

    moedp control --run runs/NAME --controller oracle|terminal|vlm --order "3,4,1,2" [--episodes 10]
                  [--workers 2] [--checkpoint best] [--condition nominal] [--vlm-url URL --vlm-model M]
                  [--out DIR]

The task's own failure (e.g. pick_two_cubes' "red before green") is switched off for these
rollouts (make_env task_failure=False); an episode succeeds when the task reaches its goal and
its subtasks were first done in the commanded order. Output in DIR (default
RUN/control/<controller>-<order>[-<expert choice>][-demo-context]): eval.json + routing.npz as
`moedp eval` writes them, and control.json:

    {"controller", "order": [names], "expert_choice", "context", "run", "checkpoint",
     "skill_map": {source, checkpoint},
     "summary": {"episodes", "successes", "success_rate", "task_successes", "fallbacks": {kind: n}},
     "episodes": [{"index", "condition", "seed", "commanded_order", "completion_order", "success",
                   "task_success", "failure", "steps", "subtask_done_steps", "fallbacks", "forced_calls",
                   "queries", "commands": [{"step", "subtask_index", "command"}]}],
     and for vlm: "vlm": {settings without the key}, "knowledge": {source, ...}, "vlm_errors": [...]}
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from moedp.atomic import atomic_path, refuse_existing
from moedp.control.context import DemoContext
from moedp.control.order import (
    CONTEXTS,
    ControlError,
    completion_order,
    done_steps,
    followed_order,
    parse_order,
)
from moedp.control.registry import ControllerSetup, build_controller
from moedp.evaluation.loop import EvalResult, conditions_for, evaluate
from moedp.policy.precision import apply_precision
from moedp.run_folder import CONTROL_FILE, open_run
from moedp.run_folder.loader import load_run_policy
from moedp.skills.build import load_or_build_skill_map


@dataclass
class ControlRun:
    report: dict  # what control.json holds
    result: EvalResult  # the rollouts, as `moedp eval` records them
    out: Path


def run_control(
    run_dir: str | os.PathLike,
    controller: str,
    order: str,
    episodes: int = 10,
    workers: int = 2,
    checkpoint: str | None = None,
    conditions: str = "nominal",
    seed: int = 0,
    max_episode_steps: int | None = None,
    sampler: str | None = None,
    num_inference_steps: int | None = None,
    video_dir: str | os.PathLike | None = None,
    videos: int = 2,
    out: str | os.PathLike | None = None,
    overwrite: bool = False,
    device: str = "cpu",
    expert_choice: str = "shares",
    context: str = "real",
    options: dict | None = None,
    precision: str = "fp32",
) -> ControlRun:
    """Roll the run out under `controller` (a name in moedp.control.registry.CONTROLLERS) commanding
    `order`; writes OUT/control.json beside `moedp eval`'s files and returns them."""
    if episodes < 1:
        raise ControlError(f"--episodes must be >= 1, got {episodes}")
    if context not in CONTEXTS:
        raise ControlError(f"--context {context!r}: expected one of {', '.join(CONTEXTS)}")
    run = open_run(run_dir)  # a local run, or org/name from the Hugging Face cache
    run_config = run.read_config()
    task = run_config.get("task")
    if not task:
        raise ControlError(f"{run.config_path}: no 'task' key; cannot tell which task to run")
    condition_names = conditions_for(task, conditions)  # a bad one fails before the policy loads
    policy, checkpoint = load_run_policy(run.path, checkpoint, device)
    apply_precision(policy, precision, device)
    skills = load_or_build_skill_map(run.path, checkpoint)
    if skills.task not in (None, task) or skills.num_experts != policy.config.moe.num_experts:
        raise ControlError(
            f"{run.skill_map_path}: made for task {skills.task!r} with {skills.num_experts} "
            f"experts, but the run is {task!r} with {policy.config.moe.num_experts}; rebuild it"
        )
    order = parse_order(order, skills.subtask_names)
    name = f"{controller}-{'-'.join(str(i + 1) for i in order)}"
    name += "" if expert_choice == "shares" else f"-{expert_choice}"
    name += "" if context == "real" else f"-{context}-context"
    out = Path(out) if out is not None else run.control_dir(name)
    refuse_existing(out / CONTROL_FILE, overwrite, ControlError, "--out DIR")
    report: dict = {
        "controller": controller,
        "order": [skills.subtask_names[i] for i in order],
        "expert_choice": expert_choice,
        "context": context,
        "run": str(run.path),
        "checkpoint": checkpoint,
        "skill_map": {"source": skills.source, "checkpoint": skills.checkpoint},
    }
    demo_context = DemoContext.from_run(policy, task, run.path) if context == "demo" else None
    setup = ControllerSetup(
        skills,
        order,
        policy.config.moe.top_k,
        policy,
        run.path,
        task,
        out,
        expert_choice,
        demo_context,
        options or {},
        report,
    )
    steering = build_controller(controller, setup)
    interactive = getattr(
        steering, "interactive", False
    )  # a person watches one rollout, without a progress bar
    eval_settings = run_config.get("eval") or {}
    result = evaluate(
        policy,
        task,
        episodes=episodes,
        conditions=condition_names,
        workers=1 if interactive else workers,
        sampler=sampler or eval_settings.get("sampler"),
        num_inference_steps=num_inference_steps
        or (None if sampler else eval_settings.get("num_inference_steps")),
        seed=seed,
        video_dir=video_dir,
        videos_per_condition=videos,
        max_steps=max_episode_steps,
        controller=steering,
        task_failure=False,
        progress=not interactive,
    )
    result.save(out)
    skills.save(out / run.skill_map_path.name)  # the map these rollouts were steered with
    report |= control_report(result.episodes, report["order"], steering)
    with atomic_path(out / CONTROL_FILE) as tmp:
        tmp.write_text(json.dumps(report, indent=2) + "\n")
    return ControlRun(report, result, out)


def control_report(episodes: list[dict], order: list[str], controller) -> dict:
    """Per-episode judgement against the commanded order, and totals."""
    records = []
    for e in episodes:
        log = controller.logs.get(e["index"])
        records.append(
            {
                "index": e["index"],
                "condition": e["condition"],
                "seed": e["seed"],
                "commanded_order": order,
                "completion_order": completion_order(done_steps(e), order),
                "success": followed_order(e, order),
                "task_success": e["success"],
                "failure": e["failure"],
                "steps": e["steps"],
                "subtask_done_steps": e["subtask_done_steps"],
                **(
                    log.to_json()
                    if log
                    else {"fallbacks": {}, "forced_calls": 0, "queries": 0, "commands": []}
                ),
            }
        )
    fallbacks = sum((Counter(r["fallbacks"]) for r in records), Counter())
    successes = sum(r["success"] for r in records)
    summary = {
        "episodes": len(records),
        "successes": successes,
        "success_rate": successes / max(len(records), 1),
        "task_successes": sum(r["task_success"] for r in records),
        "fallbacks": dict(fallbacks),
    }
    return {"summary": summary, "episodes": records}
