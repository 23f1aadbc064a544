"""Closed-loop evaluation of a policy in simulation, nominal and disturbed (paper Sec. IV-A).

    from moedp.evaluation.loop import evaluate
    result = evaluate(policy, "table_cleanup", episodes=50, conditions="both")
    result.summary["disturbed:red_cube"]["success_rate"]
    result.save("runs/NAME/eval/best-both")          # eval.json + routing.npz, each written atomically

    evaluate_run("runs/NAME")                          # what `moedp eval --run runs/NAME` does

Conditions: "nominal", or "disturbed:<object>" for each of the task's disturbance objects (the
paper's Table 1 has one row per disturbed object); `conditions` takes the grammar of
moedp.evaluation.conditions ("disturbed": all of them, "both": nominal plus all of them, comma lists).

Seeds: episode k of every condition resets its env with `eval_seed(seed, k)`, so the nominal and
the disturbed runs of episode k start from the same scene (paired). Evaluation seeds are
2**32 + a 32-bit hash of (EVAL_SEED_TAG, seed, k); demonstration seeds (`moedp.demos.collect.episode_seed`)
are 32-bit, so no evaluation scene can be a training scene.

Loop: the envs live in spawned worker processes (`moedp.evaluation.workers`), one env per worker; the
policy stays here, one `moedp.policy.runner.PolicyRunner` per env. Every n_action_steps env
steps, the To-step observation windows of all running envs (padded at the episode start by
repeating the first observation, as Diffusion Policy does) go through one batched
`predict_action` call (`predict_chunks`), and each env executes the Ta actions it got (receding
horizon). Only the keys the policy reads are transferred. Each episode draws its diffusion noise
from its own generator, seeded with its reset seed, so with DDIM (the default) an episode's
actions do not depend on the worker count or on the episodes beside it: `moedp demo`'s episode k
is `moedp eval --seed 0`'s episode k. (DDPM's per-step noise comes from one generator per
evaluation, seeded with `seed`: repeatable for the same seed and worker count.)
Starting workers costs seconds (robosuite import, env build); a trainer that evaluates
periodically can keep one pool open and pass it in:

    with WorkerPool(eval_env_spec(policy, task), size=2) as pool:
        ...  evaluate(ema_policy, task, ..., pool=pool)  # every N epochs

Records: one per episode (`EvalResult.episodes`), saved as eval.json + routing.npz; their schema
is in moedp.evaluation.records, which analysis, control and report read them by.

Controller hook (for steering): an object with `reset(env_index, info)`, called when an env
starts an episode, and `override(env_index, obs, info) -> RouterOverride | None`, called at every
policy call with the env's latest observation (the keys the policy reads) and info; `info` also
carries "episode_index", "condition", "seed" and "step" (env steps so far). env_index is the
worker slot (0..workers-1).
Envs with an override are predicted in a separate call with per-sample override weights.
A controller with `observation_view(env_index) -> callable | None` (asked right after override)
chooses what the policy is shown at that call: each observation of the window passes through the
callable (None: the real observations; `moedp control --context demo`).
A controller that sets `frame_request = (camera, size)` also gets info["frame"], that camera's
uint8 (size, size, 3) view of the env after the latest chunk (rendered in the worker).
`evaluate(..., task_failure=False)` builds envs whose task failure (e.g. pick_two_cubes' order)
does not end an episode, for a controller that commands another subtask order.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from moedp import sim
from moedp.atomic import atomic_path, refuse_existing
from moedp.errors import MoedpError
from moedp.evaluation.conditions import NOMINAL, ConditionError, disturbed_object, expand_conditions
from moedp.evaluation.records import EVAL_FILE, ROUTING_FILE, recovered, routing_arrays
from moedp.evaluation.workers import EnvSpec, EpisodeStart, Reply, WorkerPool, video_tmp_path
from moedp.policy import DiffusionPolicy
from moedp.policy.precision import apply_precision
from moedp.policy.prefetch import actions_ahead
from moedp.policy.runner import PolicyRunner, predict_chunks
from moedp.progress import progress_bar
from moedp.run_folder import open_run

# Mixed into every evaluation seed, so evaluation and collection draw unrelated streams.
EVAL_SEED_TAG = 0x6D6F6564  # "moed"
EVAL_SEED_OFFSET = 2**32  # demo seeds are < 2**32 (uint32), evaluation seeds are >= 2**32
DEFAULT_VIDEOS_PER_CONDITION = 2
VIDEO_CAMERA, VIDEO_SIZE = "agentview", 256


class EvalError(MoedpError, ValueError):
    """A bad evaluation option; the message names the option and what it accepts."""


# --- conditions and seeds ---------------------------------------------------------------------
def conditions_for(task: str, conditions: str | Sequence[str]) -> list[str]:
    """The concrete conditions that `conditions` (moedp.evaluation.conditions' grammar: "both",
    "nominal,disturbed:red_cube", ..., or a list of such terms) means for `task`."""
    spec = _task(task)
    text = conditions if isinstance(conditions, str) else ",".join(conditions)
    if not text:
        raise EvalError("conditions: empty; expected e.g. 'nominal' or 'both'")
    try:
        return expand_conditions(text, spec.disturbance_objects, f"task {spec.name!r}")
    except ConditionError as err:
        raise EvalError(str(err)) from None


def disturbance_of(task: str, condition: str) -> str | None:
    """The object a concrete condition disturbs (None for nominal); a bad name lists the valid ones."""
    if conditions_for(task, condition) != [condition]:
        raise EvalError(f"condition {condition!r}: expected one condition, nominal or disturbed:<object>")
    return disturbed_object(condition)


def eval_seed(seed: int, episode: int) -> int:
    """Reset seed of evaluation episode `episode`: the same for every condition (paired), and
    >= 2**32, so it never equals a (32-bit) demonstration seed."""
    return EVAL_SEED_OFFSET + int(np.random.SeedSequence([EVAL_SEED_TAG, seed, episode]).generate_state(1)[0])


def _task(task: str):
    try:
        return sim.get_task(task)
    except ValueError as err:
        raise EvalError(f"task: {err}") from None


# --- results ------------------------------------------------------------------------------------
@dataclass
class EvalResult:
    task: str
    subtask_names: list[str]
    conditions: list[str]
    settings: dict[str, Any]
    episodes: list[dict[str, Any]]
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def summary(self) -> dict[str, dict[str, Any]]:
        """{condition: success_rate, episodes, mean_steps, mean_subtasks_completed,
        disturbance_fired_rate, recovered_rate, failures {reason category: count}}."""
        out = {}
        for condition in self.conditions:
            eps = [e for e in self.episodes if e["condition"] == condition]
            n = max(len(eps), 1)
            out[condition] = {
                "success_rate": sum(e["success"] for e in eps) / n,
                "episodes": len(eps),
                "mean_steps": sum(e["steps"] for e in eps) / n,
                "mean_subtasks_completed": sum(e["subtasks_completed"] for e in eps) / n,
                "disturbance_fired_rate": sum(e["disturbance_fired"] for e in eps) / n,
                # of the episodes where it fired (None: it never fired)
                "recovered_rate": _rate([e["recovered"] for e in eps if e.get("recovered") is not None]),
                # grouped by the part before ":" (the details stay in the episode records)
                "failures": dict(Counter(e["failure"].split(":")[0] for e in eps if e["failure"])),
            }
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "subtask_names": self.subtask_names,
            "conditions": self.conditions,
            "settings": self.settings,
            "summary": self.summary,
            "timing": self.timing,
            "routing_file": ROUTING_FILE,
            "episodes": [{k: v for k, v in e.items() if k != "routing"} for e in self.episodes],
        }

    def routing_arrays(self) -> dict[str, np.ndarray]:
        return routing_arrays(self.episodes)

    def save(self, out_dir: str | Path) -> Path:
        """Write out_dir/routing.npz, then out_dir/eval.json (each atomically); returns eval.json's path."""
        out_dir = Path(out_dir)
        with atomic_path(out_dir / ROUTING_FILE) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(
                f, **self.routing_arrays()
            )  # a file object: savez would append ".npz" to a path
        with atomic_path(out_dir / EVAL_FILE) as tmp:
            tmp.write_text(json.dumps(self.to_json(), indent=2) + "\n")
        return out_dir / EVAL_FILE


def _rate(flags: list[bool]) -> float | None:
    return sum(flags) / len(flags) if flags else None


# --- the evaluation loop --------------------------------------------------------------------------
@dataclass
class _Planned:
    index: int
    condition: str
    disturbance: str | None
    episode: int
    seed: int
    video_path: str | None


@dataclass
class _Running:
    plan: _Planned
    runner: PolicyRunner  # the episode's observation window, action queue and noise generator
    info: dict
    steps: int = 0
    calls: list[dict] = field(default_factory=list)
    started: float = field(default_factory=time.monotonic)
    frame: np.ndarray | None = None  # the controller's view (when it asked for one)
    done_steps: list | None = None  # first env step each subtask was done, from the worker


def evaluate(
    policy,
    task: str,
    episodes: int = 50,
    conditions=(NOMINAL,),
    workers: int = 2,
    sampler: str | None = None,
    num_inference_steps: int | None = None,
    seed: int = 0,
    video_dir: str | Path | None = None,
    videos_per_condition: int = DEFAULT_VIDEOS_PER_CONDITION,
    max_steps: int | None = None,
    progress: bool = True,
    controller=None,
    pool: WorkerPool | None = None,
    task_failure: bool = True,
) -> EvalResult:
    """Run `episodes` episodes of `task` per condition with `policy` (a DiffusionPolicy).

    sampler / num_inference_steps: None uses the policy config's. max_steps cuts every episode
    after that many env steps (counted as "timeout"; default and upper bound: the task horizon),
    for quick checks and tests. pool: an open `WorkerPool` for the policy's `eval_env_spec` to
    reuse across evaluations (then `workers` is ignored). task_failure=False: the task's own
    failure does not end episodes (see the module docstring). The caller sets torch's thread count.
    The sim dominates the time; workers above the CPU core count still help a little, since
    cores idle while the (lockstep) policy call runs.
    """

    task_spec = _task(task)
    conditions = conditions_for(task, conditions)
    if episodes < 1:
        raise EvalError(f"episodes must be >= 1, got {episodes}")
    if sampler is not None and sampler not in policy.samplers:
        raise EvalError(
            f"sampler must be one of {', '.join(sorted(policy.samplers))} or None, got {sampler!r}"
        )
    if num_inference_steps is not None and num_inference_steps < 1:
        raise EvalError(f"num_inference_steps must be >= 1 or None, got {num_inference_steps}")
    if max_steps is not None and max_steps < 1:
        raise EvalError(f"max_steps must be >= 1 or None, got {max_steps}")
    if videos_per_condition < 0:
        raise EvalError(f"videos_per_condition must be >= 0, got {videos_per_condition}")
    if controller is not None and not (
        callable(getattr(controller, "reset", None)) and callable(getattr(controller, "override", None))
    ):
        raise EvalError(
            "controller must have reset(env_index, info) and override(env_index, obs, info) methods"
        )
    max_steps = min(max_steps or task_spec.horizon, task_spec.horizon)
    config = policy.config
    spec = eval_env_spec(
        policy, task, frame=getattr(controller, "frame_request", None), task_failure=task_failure
    )
    plan = _plan(task, conditions, episodes, seed, video_dir, videos_per_condition)

    owns_pool = pool is None
    if owns_pool:
        pool = WorkerPool(spec, workers).__enter__()
    elif pool.spec != spec:
        raise EvalError(f"pool: built for {pool.spec}, but this policy and task need {spec}")
    was_training = policy.training
    policy.eval()
    generator = torch.Generator().manual_seed(seed)  # DDPM's per-step noise only (see predict_chunks)
    runners = {slot: PolicyRunner(policy, sampler, num_inference_steps) for slot in range(pool.size)}
    timing = {"policy_seconds": 0.0, "policy_rounds": 0, "env_steps": 0}
    records: list[dict | None] = [None] * len(plan)
    started, restarts = time.monotonic(), pool.restarts
    try:
        _check_observations(pool.describe(), config, task)
        queue, running = deque(plan), {}
        bar = progress_bar(total=len(plan), unit="episode", desc=f"eval {task}", disable=not progress)

        def finish(slot: int, run: _Running, reply: Reply) -> None:
            records[run.plan.index] = _episode_record(run, reply, config, task_spec)
            timing["env_steps"] += records[run.plan.index]["steps"]
            running.pop(slot, None)
            done = [r for r in records if r is not None]
            bar.set_postfix(
                condition=run.plan.condition,
                success=f"{sum(r['success'] for r in done) / len(done):.0%}",
                refresh=False,
            )
            bar.update(1)

        while queue or running:
            starts = {slot: queue.popleft() for slot in range(pool.size) if slot not in running and queue}
            resets = (
                pool.request(
                    {
                        slot: ("reset", EpisodeStart(p.disturbance, p.seed, max_steps, p.video_path))
                        for slot, p in starts.items()
                    }
                )
                if starts
                else {}
            )
            for slot, reply in resets.items():
                runner = runners[slot]
                runner.reset(seed=starts[slot].seed)  # the episode's own noise: independent of its neighbours
                for obs in reply.obs:
                    runner.observe(obs)
                run = _Running(
                    starts[slot],
                    runner,
                    reply.info or {},
                    frame=reply.frame,
                    done_steps=reply.subtask_done_steps,
                )
                if reply.done:
                    finish(slot, run, reply)
                    continue
                running[slot] = run
                if controller is not None:
                    controller.reset(slot, _controller_info(run))
            if not running:
                continue
            tic = time.monotonic()
            actions = _policy_step(running, controller, generator)
            timing["policy_seconds"] += time.monotonic() - tic
            timing["policy_rounds"] += 1  # batched calls, over all running envs
            for slot, reply in pool.request({slot: ("step", a) for slot, a in actions.items()}).items():
                run = running[slot]
                for obs in reply.obs:
                    run.runner.observe(obs)
                if reply.info is not None:  # None: the worker crashed; keep what it last reported
                    run.info, run.steps = reply.info, reply.steps
                    run.frame, run.done_steps = reply.frame, reply.subtask_done_steps
                if reply.done:
                    finish(slot, run, reply)
        bar.close()
    finally:
        policy.train(was_training)
        if owns_pool:
            pool.close()
    wall = time.monotonic() - started
    timing |= {
        "wall_seconds": wall,
        "env_steps_per_second": timing["env_steps"] / max(wall, 1e-9),
        "worker_restarts": pool.restarts - restarts,
    }
    settings = {
        "episodes_per_condition": episodes,
        "workers": pool.size,
        "sampler": sampler or config.diffusion.sampler,
        "precision": policy.precision,
        "num_inference_steps": num_inference_steps
        or policy.default_inference_steps(sampler or config.diffusion.sampler),
        "seed": seed,
        "eval_seed_tag": EVAL_SEED_TAG,
        "max_steps": max_steps,
        "n_obs_steps": config.n_obs_steps,
        "n_action_steps": config.n_action_steps,
        "policy": {
            "moe": config.is_moe,
            "num_experts": config.moe.num_experts if config.is_moe else None,
            "top_k": config.moe.top_k if config.is_moe else None,
        },
        "controller": type(controller).__name__ if controller is not None else None,
    }
    return EvalResult(task, list(task_spec.subtask_names), conditions, settings, records, timing)


def eval_env_spec(
    policy, task: str, frame: tuple[str, int] | None = None, task_failure: bool = True
) -> EnvSpec:
    """The worker env spec a policy needs on a task: its observation keys, cameras and history;
    frame: (camera, size) rendered for a controller after every chunk (None: no frames)."""
    encoder = policy.config.encoder
    height, width = encoder.image_size
    if encoder.cameras and height != width:
        raise EvalError(
            f"policy encoder.image_size must be square for the simulator's cameras, got {encoder.image_size}"
        )
    return EnvSpec(
        task=task,
        observations="image" if encoder.cameras else "lowdim",
        obs_keys=(*encoder.lowdim, *encoder.cameras),
        image_size=int(height),
        history=policy.config.n_obs_steps,
        video_camera=VIDEO_CAMERA,
        video_size=VIDEO_SIZE,
        frame_camera=frame[0] if frame else None,
        frame_size=int(frame[1]) if frame else VIDEO_SIZE,
        task_failure=bool(task_failure),
    )


def _plan(task, conditions, episodes, seed, video_dir, videos_per_condition) -> list[_Planned]:
    plan = []
    for condition in conditions:
        for k in range(episodes):
            video = None
            if video_dir is not None and k < videos_per_condition:
                video = str(Path(video_dir) / f"{condition.replace(':', '-')}_ep{k:03d}.mp4")
            plan.append(
                _Planned(len(plan), condition, disturbance_of(task, condition), k, eval_seed(seed, k), video)
            )
    return plan


def _check_observations(description: dict, config, task: str) -> None:
    shapes = description["obs_shapes"]
    wrong = [
        f"{key} {shapes.get(key, 'missing')} (policy expects {field.shape})"
        for key, field in config.observation_spec().items()
        if shapes.get(key) != field.shape
    ]
    if wrong:
        available = ", ".join(f"{k} {v}" for k, v in shapes.items())
        raise EvalError(
            f"the policy's observations do not fit task {task!r}: {'; '.join(wrong)}. "
            f"The env provides: {available}"
        )


def _controller_info(run: _Running) -> dict:
    info = {
        **run.info,
        "episode_index": run.plan.index,
        "condition": run.plan.condition,
        "seed": run.plan.seed,
        "step": run.steps,
    }
    if run.frame is not None:
        info["frame"] = run.frame
    return info


def _policy_step(running: dict[int, _Running], controller, generator) -> dict[int, np.ndarray]:
    """One batched prediction for every running env (two when a controller overrides some):
    slot -> the (Ta, 7) actions to execute."""

    if controller is not None:
        view = getattr(controller, "observation_view", None)
        for slot, run in running.items():
            try:
                run.runner.override = controller.override(slot, run.runner.history[-1], _controller_info(run))
                if view is not None:
                    run.runner.view = view(slot)
            except ValueError as err:
                raise EvalError(f"controller.override: {err}") from None
    predict_chunks([running[slot].runner for slot in sorted(running)], generator)
    actions = {}
    for slot, run in running.items():
        actions[slot] = run.runner.take_actions()
        call = {"step": run.steps, "subtask": int(run.info.get("subtask_index", -1))}
        if (r := run.runner.routing) is not None:
            call |= {
                "probs": r.probs[-1].cpu().numpy(),
                "indices": r.indices[-1].cpu().numpy(),
                "weights": r.weights[-1].cpu().numpy(),
                "overridden": bool(r.overridden),
            }
        run.calls.append(call)
    return actions


def _episode_record(run: _Running, reply: Reply, config, task_spec) -> dict[str, Any]:
    subtask_names = task_spec.subtask_names
    if reply.info is None and run.plan.video_path is not None:
        video_tmp_path(run.plan.video_path).unlink(missing_ok=True)  # the worker died mid-video
    info = reply.info or run.info  # a crashed worker sends no info: keep the last one it sent
    done = [name for name, d in zip(subtask_names, info.get("subtasks_done", [])) if d]
    disturbance = info.get("disturbance") or {}
    steps = reply.steps if reply.info is not None else run.steps
    done_steps = (reply.subtask_done_steps if reply.info is not None else run.done_steps) or [None] * len(
        subtask_names
    )
    return {
        "index": run.plan.index,
        "condition": run.plan.condition,
        "episode": run.plan.episode,
        "seed": run.plan.seed,
        "success": bool(reply.success),
        "steps": int(steps),
        "subtasks_completed": len(done),
        "subtasks_done": done,
        "final_subtask_index": int(info.get("subtask_index", 0)),
        "disturbance_fired": bool(disturbance.get("fired", False)),
        "disturbance_step": disturbance.get("step"),
        "recovered": recovered(task_spec, disturbance, dict(zip(subtask_names, done_steps))),
        "subtask_done_steps": dict(zip(subtask_names, done_steps)),
        "failure": reply.failure,
        "policy_calls": len(run.calls),
        "video": reply.video_path,
        "seconds": round(time.monotonic() - run.started, 3),
        "routing": _routing_arrays(run.calls, config),
    }


def _routing_arrays(calls: list[dict], config) -> dict[str, np.ndarray]:
    arrays = {
        "steps": np.array([c["step"] for c in calls], dtype=np.int64),
        "subtask": np.array([c["subtask"] for c in calls], dtype=np.int64),
    }
    if not config.is_moe:
        return arrays
    n = config.moe.num_experts
    k = max((len(c["indices"]) for c in calls), default=config.moe.top_k)
    indices = np.full((len(calls), k), -1, dtype=np.int64)
    weights = np.zeros((len(calls), k), dtype=np.float32)
    for row, c in enumerate(calls):
        indices[row, : len(c["indices"])] = c["indices"]
        weights[row, : len(c["weights"])] = c["weights"]
    arrays |= {
        "probs": np.array([c["probs"] for c in calls], dtype=np.float32).reshape(len(calls), n),
        "indices": indices,
        "weights": weights,
        "overridden": np.array([c["overridden"] for c in calls], dtype=bool),
    }
    return arrays


# --- a run folder (`moedp eval`) -------------------------------------------------------------
def evaluate_run(
    run_dir: str | os.PathLike,
    checkpoint: str | None = None,
    episodes: int | None = None,
    conditions: str | None = None,
    workers: int | None = None,
    sampler: str | None = None,
    num_inference_steps: int | None = None,
    seed: int = 0,
    max_episode_steps: int | None = None,
    video_dir: str | os.PathLike | None = None,
    videos: int | None = None,
    out: str | os.PathLike | None = None,
    overwrite: bool = False,
    device: str = "cpu",
    precision: str = "fp32",
    n_action_steps: int | None = None,
) -> tuple[EvalResult, Path]:
    """`moedp eval`: evaluate a run folder's policy (the checkpoint rule of moedp.run_folder), with
    the run's own eval settings where an option is left out; saved to `out` (default
    RUN/eval/<checkpoint>-<conditions>, see RunFolder.eval_dir). n_action_steps: execute that many
    actions of each predicted chunk instead of the run's (inference only; at most horizon -
    n_obs_steps + 1). Returns (result, out)."""
    run = open_run(run_dir)  # a local run, or org/name from the Hugging Face cache
    run_config = run.read_config()
    if not run_config.get("task"):
        raise EvalError(f"{run.config_path}: no 'task' key; cannot tell which task to evaluate")
    eval_config = run_config.get("eval") or {}
    name, policy_dir = run.resolve_checkpoint(checkpoint)
    conditions = conditions or eval_config.get("conditions", "both")
    out = Path(out) if out is not None else run.eval_dir(name, conditions, n_action_steps)
    refuse_existing(out / EVAL_FILE, overwrite, EvalError, "--out DIR")
    task = run_config["task"]
    names = conditions_for(task, conditions)  # a bad condition fails before the policy loads
    policy = DiffusionPolicy.from_pretrained(policy_dir, map_location=device)
    apply_precision(policy, precision, device)  # auto: bf16 where the hardware has it
    if n_action_steps is not None:
        top = actions_ahead(policy.config)
        if not 1 <= n_action_steps <= top:
            raise EvalError(
                f"n_action_steps must be in [1, {top}] (horizon - n_obs_steps + 1), got {n_action_steps}"
            )
        policy.config.n_action_steps = n_action_steps  # what each chunk executes; training never saw it
    result = evaluate(
        policy,
        task,
        episodes=episodes or eval_config.get("episodes", 50),
        conditions=names,
        workers=workers or eval_config.get("workers", 2),
        sampler=sampler or eval_config.get("sampler"),
        num_inference_steps=num_inference_steps
        or (None if sampler else eval_config.get("num_inference_steps")),
        seed=seed,
        video_dir=video_dir,
        videos_per_condition=DEFAULT_VIDEOS_PER_CONDITION if videos is None else videos,
        max_steps=max_episode_steps,
    )
    result.save(out)
    return result, out


def format_summary(result: EvalResult) -> str:
    t = result.timing
    lines = [
        f"{result.task}: {result.settings['sampler']}-{result.settings['num_inference_steps']}, "
        f"{t['env_steps']} env steps in {t['wall_seconds']:.0f} s ({t['env_steps_per_second']:.0f} steps/s)",
        f"  {'condition':28s} {'success':>8s} {'steps':>7s} {'subtasks':>8s} {'fired':>6s}  failures",
    ]
    for condition, s in result.summary.items():
        failures = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "-"
        lines.append(
            f"  {condition:28s} {s['success_rate']:8.0%} {s['mean_steps']:7.1f} "
            f"{s['mean_subtasks_completed']:8.2f} {s['disturbance_fired_rate']:6.0%}  {failures}"
        )
    return "\n".join(lines)
