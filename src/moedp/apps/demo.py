"""The demo (`moedp demo`): see MoE-DP against DP in a few minutes, without training anything.

    moedp demo [--episodes 3] [--out moedp-demo] [--overwrite] [--workers 2]
    moedp demo --checkpoint RUN_OR_POLICY [--checkpoint ...] [--task TASK]   # your own runs

By default it loads the small low-dim DP and MoE-DP checkpoints shipped in the package
(kitchen_cleanup, trained by the project with the `cpu_lowdim` preset, see
src/moedp/demo_weights/README.md), rolls each out for --episodes nominal and --episodes
disturbed episodes (the same scenes for both policies), and writes into --out:

    results.md / results.json        success and recovery per policy and condition, and per
                                     episode (recovered: after the disturbance the policy
                                     completed the subtask it interrupted); results.json also each
                                     episode's scene seed (those of `moedp eval --seed 0`'s first
                                     episodes, which it reproduces: same scenes, same noise)
    dp_vs_moe_dp_disturbed.mp4       disturbed episode 0, DP | MoE-DP (expert overlay)
    moe_dp_nominal_vs_disturbed.mp4  MoE-DP's episode 0, nominal | disturbed (expert overlay)
    dp_nominal_vs_disturbed.mp4      the same for DP
    timeline_moe_dp_disturbed.png    MoE-DP's router over disturbed episode 0

An earlier demo in --out (its results.md) is replaced only with --overwrite.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import torch

from moedp.analysis.evaluations import episode_record
from moedp.analysis.overlay import annotate_episode, annotate_plain, read_frames, side_by_side
from moedp.analysis.plots import plot_timeline
from moedp.atomic import refuse_existing
from moedp.errors import MoedpError
from moedp.evaluation.conditions import NOMINAL
from moedp.evaluation.loop import conditions_for, evaluate
from moedp.policy import DiffusionPolicy
from moedp.policy.precision import apply_precision
from moedp.policy.variants import label_of_policy
from moedp.run_folder import RunFolder, RunFolderError, is_policy_folder, locate
from moedp.video import VideoWriter

BUNDLED_TASK = "kitchen_cleanup"  # where the disturbed gap holds over seeds (docs/results.md)
BUNDLED = Path(__file__).parent.parent / "demo_weights" / BUNDLED_TASK  # dp/ and moe_dp/ policy folders
DEMO_SEED = 0  # evaluate's seed: episode k is `moedp eval --seed 0`'s episode k (the same scene and noise)


class DemoError(MoedpError, ValueError):
    """A checkpoint or option the demo cannot use; the message names it."""


def _policy_dir(path: Path) -> tuple[Path, str | None]:
    """(policy folder, task from the run's config or None)."""
    try:
        path = locate(path, "--checkpoint")  # a Hub repo id -> its folder in the Hugging Face cache
    except RunFolderError as e:
        raise DemoError(str(e)) from None
    run = RunFolder(path)
    if run.is_run():
        try:  # the rule every command follows: best if the run has one, else latest
            return run.resolve_checkpoint()[1], run.read_config().get("task")
        except RunFolderError as e:
            raise DemoError(f"--checkpoint {path}: {e}") from None
    if is_policy_folder(path):
        return path, None
    raise DemoError(
        f"--checkpoint {path}: expected a run folder written by `moedp train` or a policy folder "
        "(model.safetensors + config.json)"
    )


def load_policies(checkpoints: list[Path] | None, task: str | None, precision: str = "fp32"):
    """[(label, policy)], DP first, and the task they run."""

    if not checkpoints:
        if not BUNDLED.is_dir():
            raise DemoError(
                f"the bundled demo weights are missing ({BUNDLED}); reinstall moedp or pass --checkpoint"
            )
        dirs, tasks = [BUNDLED / "dp", BUNDLED / "moe_dp"], [BUNDLED_TASK]
    else:
        if len(checkpoints) > 2:
            raise DemoError(
                f"--checkpoint given {len(checkpoints)} times; the demo compares at most two policies"
            )
        found = [_policy_dir(p) for p in checkpoints]
        dirs, tasks = [d for d, _ in found], [t for _, t in found if t]
    task = task or (tasks[0] if tasks else None)
    if task is None:
        raise DemoError("--task is needed: a bare policy folder does not say which task it was trained on")
    policies = []
    for d in dirs:
        policy = DiffusionPolicy.from_pretrained(d)
        policy.eval()
        apply_precision(policy, precision, "cpu")
        policies.append((label_of_policy(policy.config), policy))
    labels = [label for label, _ in policies]
    if len(set(labels)) < len(labels):  # two of a kind: tell them apart by folder
        policies = [
            (f"{label} ({d.parent.parent.name if d.name == 'policy' else d.name})", p)
            for (label, p), d in zip(policies, dirs)
        ]
    return sorted(policies, key=lambda lp: lp[1].config.is_moe), task


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in label.lower()).strip("_").replace("__", "_")


def write_outputs(
    out: Path, task: str, disturbed: str, results: dict, subtask_names: list[str]
) -> list[Path]:
    """Videos, timeline and tables from {label: EvalResult}; returns the files written."""

    def first(label, condition):
        return next(e for e in results[label].episodes if e["condition"] == condition and e["episode"] == 0)

    def panel(label, condition):
        e = first(label, condition)
        if e["video"] is None or not len(e["routing"]["steps"]):
            return None
        title = (
            f"{label}  {condition.replace('disturbed:', 'dist. ')}  {'success' if e['success'] else 'fail'}"
        )
        frames = read_frames(e["video"])
        return (
            annotate_episode(frames, e, subtask_names, title)
            if "probs" in e["routing"]
            else annotate_plain(frames, e, title)
        )

    written = []
    labels = list(results)
    pairs = []
    if len(labels) == 2:
        pairs.append(
            (
                f"{_slug(labels[0])}_vs_{_slug(labels[1])}_disturbed.mp4",
                (labels[0], disturbed),
                (labels[1], disturbed),
            )
        )
    for label in labels:
        pairs.append((f"{_slug(label)}_nominal_vs_disturbed.mp4", (label, "nominal"), (label, disturbed)))
    for name, left, right in pairs:
        panels = [panel(*left), panel(*right)]
        if any(p is None for p in panels):
            continue
        with VideoWriter(out / name, fps=20) as video:
            for frame in side_by_side(*panels):
                video.add(frame)
        written.append(out / name)

    for label in labels:
        e = first(label, disturbed)
        routing = e["routing"]
        if "probs" not in routing or not len(routing["steps"]):
            continue
        path = out / f"timeline_{_slug(label)}_disturbed.png"
        plot_timeline(
            path,
            routing["probs"],
            routing["subtask"],
            subtask_names,
            steps=routing["steps"],
            end_step=e["steps"],
            disturbance_step=e["disturbance_step"] if e["disturbance_fired"] else None,
            overridden=routing["overridden"],
            dominant=episode_record(routing).dominant,
            title=f"{label} on {task}, {disturbed}, episode 0",
        )
        written.append(path)

    table = {
        label: {
            c: {
                k: s[k]
                for k in ("success_rate", "episodes", "mean_subtasks_completed", "disturbance_fired_rate")
            }
            for c, s in r.summary.items()
        }
        for label, r in results.items()
    }
    # the scene (reset) seed of every episode: evaluate's eval_seed(DEMO_SEED, k), the first episodes of
    # `moedp eval --seed 0`, which with per-episode noise (DDIM) run the same actions
    fields = ("condition", "episode", "seed", "success", "recovered", "steps")
    episodes = {label: [{k: e.get(k) for k in fields} for e in r.episodes] for label, r in results.items()}
    (out / "results.json").write_text(
        json.dumps(
            {
                "task": task,
                "conditions": ["nominal", disturbed],
                "eval_seed": DEMO_SEED,
                "results": table,
                "episodes": episodes,
            },
            indent=2,
        )
        + "\n"
    )
    lines = [
        f"# moedp demo: {task}",
        "",
        "| policy | condition | success | recovered | subtasks done / episode |",
        "| --- | --- | --- | --- | --- |",
    ]
    for label, r in results.items():
        for c, s in table[label].items():
            n = s["episodes"]
            flags = [
                e["recovered"] for e in r.episodes if e["condition"] == c and e.get("recovered") is not None
            ]
            recovered = f"{sum(flags)}/{len(flags)}" if flags else "–"
            lines.append(
                f"| {label} | {c} | {round(s['success_rate'] * n)}/{n} | {recovered} | "
                f"{s['mean_subtasks_completed']:.2f} |"
            )
    # per episode, the same scene for every policy: did it succeed, and after the disturbance did it
    # complete the subtask it interrupted (recovered)?
    lines += [
        "",
        "| condition | episode | scene seed | " + " | ".join(results) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in results) + " |",
    ]
    for e in next(iter(episodes.values())):
        cells = []
        for label in results:
            mine = next(
                x for x in episodes[label] if (x["condition"], x["episode"]) == (e["condition"], e["episode"])
            )
            text = "success" if mine["success"] else "fail"
            if mine["recovered"] is not None:
                text += ", recovered" if mine["recovered"] else ", not recovered"
            elif mine["condition"] != "nominal":
                text += ", did not fire"  # the object was never lifted
            cells.append(text)
        lines.append(f"| {e['condition']} | {e['episode']} | {e['seed']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "recovered: the disturbance fired and the policy then completed the subtask it interrupted.",
    ]
    (out / "results.md").write_text("\n".join(lines) + "\n")
    return [out / "results.md", out / "results.json", *written]


def demo(
    checkpoints: list[Path] | None = None,
    task: str | None = None,
    condition: str | None = None,
    episodes: int = 3,
    workers: int = 2,
    max_episode_steps: int | None = None,
    out: Path = Path("moedp-demo"),
    overwrite: bool = False,
    precision: str = "fp32",
) -> int:
    """Roll the policies out (the bundled ones without `checkpoints`) and write the demo into `out`.
    `condition` (the condition grammar) picks the disturbed condition: its first disturbed one."""
    if episodes < 1:
        raise DemoError(f"--episodes must be >= 1, got {episodes}")
    out = Path(out)
    refuse_existing(out / "results.md", overwrite, DemoError, "--out DIR")
    torch.set_num_threads(1)  # the env workers take the other cores
    started = time.monotonic()
    policies, task = load_policies(checkpoints, task, precision)
    # a bad name fails here, listing the valid ones
    disturbed = next((c for c in conditions_for(task, condition or "disturbed") if c != NOMINAL), None)
    if disturbed is None:
        raise DemoError(f"--condition {condition!r}: expected a disturbed condition (nominal is always run)")
    out.mkdir(parents=True, exist_ok=True)
    raw = out / ".raw"
    results = {}
    try:
        for label, policy in policies:
            print(f"{label}: {episodes} nominal + {episodes} {disturbed} episodes of {task}", flush=True)
            results[label] = evaluate(
                policy,
                task,
                episodes=episodes,
                conditions=[NOMINAL, disturbed],
                workers=workers,
                seed=DEMO_SEED,
                video_dir=raw / _slug(label),
                videos_per_condition=1,
                max_steps=max_episode_steps,
                progress=True,
            )
        names = next(iter(results.values())).subtask_names
        written = write_outputs(out, task, disturbed, results, names)
    finally:
        shutil.rmtree(raw, ignore_errors=True)
    print((out / "results.md").read_text())
    print("wrote:\n" + "\n".join(f"  {p}" for p in written))
    print(f"done in {time.monotonic() - started:.0f} s")
    return 0
