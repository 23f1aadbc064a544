"""Skill-decomposition analysis (`moedp analyze`) of an MoE-DP run (paper Sec. IV-E).

    moedp analyze --run runs/NAME [--eval EVAL_DIR] [--out DIR] [--overwrite] [--checkpoint best|latest]
                  [--timelines K] [--share-threshold 0.1] [--video [--video-episodes K] [--video-condition C]]

1. routes every demo step of the run's dataset through the policy's encoder + router (offline);
2. reads an evaluation (--eval, default: the newest RUN/eval/* with routing.npz; none: demos only);
3. writes into --out (default RUN/analysis/):
     analysis.json              the metrics below for "demos" and each evaluation condition
     skill_map.json             subtask -> experts, expert -> phase (also written to RUN/skill_map.json,
                                where the controllers look for it)
     timeline_*.png             router probabilities over time for the first K demos / episodes per condition
     co_occurrence_*.png        expert x subtask matrix per record; utilisation.png: experts' shares
     overlay_ep*.mp4            with --video: nominal | disturbed rollouts with the dominant expert drawn
   an earlier analysis there (analysis.json) is replaced only with --overwrite, checked before any work.

analysis.json:
    format "moedp-analysis/1", run, task, checkpoint, num_experts, top_k, subtask_names, warnings [text],
    demos: {dataset, demos, <metrics>}, eval: null | {dir, seed, conditions: {name: {episodes,
    success_rate, <metrics>}}}, skill_map, figures [file names], videos [overlay records]
    <metrics> (moedp.analysis.metrics.summarize): calls, labelled_calls, utilisation (N,),
    experts_used, mean_entropy (nats), mean_entropy_normalised, co_occurrence (N x S counts),
    purity, purity_chance, nmi (arithmetic-mean normalisation)

A DP run has no router: the command says so and exits with status 1.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from moedp import sim
from moedp.analysis import AnalysisError, plots
from moedp.analysis.demos import route_demos
from moedp.analysis.evaluations import episode_record, latest_evaluation, load_evaluation
from moedp.analysis.metrics import co_occurrence, summarize
from moedp.analysis.overlay import overlay_videos
from moedp.atomic import atomic_path, refuse_existing
from moedp.evaluation.conditions import NOMINAL, check_conditions, expand_conditions
from moedp.run_folder import open_run
from moedp.run_folder.loader import load_run_policy
from moedp.skills.skill_map import DEFAULT_SHARE_THRESHOLD, skill_map_from_counts

FORMAT = "moedp-analysis/1"


def analyze(
    run_dir: str | os.PathLike,
    eval_dir: str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
    overwrite: bool = False,
    checkpoint: str | None = None,
    timelines: int = 3,
    share_threshold: float = DEFAULT_SHARE_THRESHOLD,
    video: bool = False,
    video_episodes: int = 1,
    video_condition: str | None = None,
    max_episode_steps: int | None = None,
    workers: int = 2,
) -> dict:
    """Analyse the run (see the module docstring); returns what analysis.json holds, plus "out"."""
    run = open_run(run_dir)  # a local run, or org/name from the Hugging Face cache
    for option, value in (("--timelines", timelines), ("--video-episodes", video_episodes)):
        if value < 0:
            raise AnalysisError(f"{option} must be >= 0, got {value}")
    if not 0 <= share_threshold <= 1:
        raise AnalysisError(f"--share-threshold must be in [0, 1], got {share_threshold}")
    out = Path(out) if out is not None else run.analysis_dir
    refuse_existing(out / "analysis.json", overwrite, AnalysisError, "--out DIR")
    run_config = run.read_config()
    task = run_config.get("task")
    disturbed = None
    if video_condition is not None and set(check_conditions(video_condition).split(",")) == {NOMINAL}:
        raise AnalysisError(
            f"--video-condition {video_condition!r}: expected a disturbed condition, "
            f"e.g. disturbed:red_cube (nominal is always the left panel)"
        )
    if video and video_episodes:
        if not task:
            raise AnalysisError(f"{run.config_path}: no task; --video needs a simulation task")
        spec = sim.get_task(task)
        disturbed = next(
            c
            for c in expand_conditions(video_condition or "disturbed", spec.disturbance_objects, task)
            if c != NOMINAL
        )
    policy, checkpoint = load_run_policy(run.path, checkpoint)  # refuses DP runs
    out.mkdir(parents=True, exist_ok=True)
    figures: list[str] = []

    def figure(path: Path) -> None:
        figures.append(path.name)

    # -- demonstrations ----------------------------------------------------------------------------
    data = run.training_data()
    dataset = data.dataset
    demos = route_demos(policy, dataset, data.key_map, data.demos)
    names, s = demos.subtask_names, len(demos.subtask_names)
    demo_record = demos.record()
    records = {"demos": demo_record}
    used = np.unique(demos.subtask)
    warnings = []
    if len(used) < 2:
        warnings.append(
            f"{dataset}: every demo step has one subtask label "
            f"({names[int(used[0])] if len(used) else 'none'!r}), so purity and NMI are 1 by construction "
            "and the skill map is trivial; label subtasks (moedp collect, MimicGen term signals, "
            "LeRobot data.subtask_column)"
        )
    analysis = {
        "format": FORMAT,
        "run": str(run.path),
        "task": task,
        "checkpoint": checkpoint,
        "num_experts": policy.moe.num_experts,
        "top_k": policy.moe.top_k,
        "subtask_names": names,
        "warnings": warnings,
        "demos": {"dataset": str(dataset), "demos": len(demos.demo_names), **summarize(demo_record, s)},
    }
    for i in range(min(timelines, len(demos.demo_names))):
        ep = demos.episode(i)
        figure(
            plots.plot_timeline(
                out / f"timeline_demo_{i}.png",
                ep["probs"],
                ep["subtask"],
                names,
                title=f"{demos.demo_names[i]} (demonstration, {checkpoint} policy)",
            )
        )

    counts = co_occurrence(demo_record.dominant, demo_record.subtask, demo_record.num_experts, s)
    skills = skill_map_from_counts(
        counts, names, share_threshold, task=task, source="demos", checkpoint=checkpoint
    )
    skills.save(run.skill_map_out_path)  # never into the Hugging Face cache
    skills.save(out / run.skill_map_path.name)
    analysis["skill_map"] = str(run.skill_map_path)

    # -- an evaluation ----------------------------------------------------------------------------
    eval_dir = eval_dir or latest_evaluation(run.path)
    analysis["eval"] = None
    if eval_dir is not None:
        evaluation = load_evaluation(eval_dir)
        if evaluation.subtask_names != names:
            raise AnalysisError(
                f"--eval {eval_dir}: subtask_names {evaluation.subtask_names} differ from the "
                f"dataset's {names}; is it an evaluation of this run's task?"
            )
        summary = evaluation.meta.get("summary", {})
        conditions = {}
        for condition in evaluation.conditions:
            record = evaluation.record(condition)
            if record is None:
                continue
            records[condition] = record
            conditions[condition] = {
                "episodes": len(evaluation.condition_episodes(condition)),
                "success_rate": summary.get(condition, {}).get("success_rate"),
                **summarize(record, s),
            }
            for episode in evaluation.condition_episodes(condition)[:timelines]:
                routing = episode["routing"]
                if not len(routing["steps"]):
                    continue
                outcome = "success" if episode["success"] else (episode.get("failure") or "fail")
                name = f"timeline_{condition.replace(':', '-')}_ep{episode['episode']}.png"
                figure(
                    plots.plot_timeline(
                        out / name,
                        routing["probs"],
                        routing["subtask"],
                        names,
                        steps=routing["steps"],
                        end_step=episode["steps"],
                        overridden=routing["overridden"],
                        dominant=episode_record(routing).dominant,
                        disturbance_step=episode.get("disturbance_step")
                        if episode.get("disturbance_fired")
                        else None,
                        title=f"{condition} episode {episode['episode']} ({outcome})",
                    )
                )
        analysis["eval"] = {
            "dir": str(eval_dir),
            "seed": evaluation.meta.get("settings", {}).get("seed", 0),
            "conditions": conditions,
        }

    for name, record in records.items():
        counts = co_occurrence(record.dominant, record.subtask, record.num_experts, s)
        figure(
            plots.plot_co_occurrence(
                out / f"co_occurrence_{name.replace(':', '-')}.png",
                counts,
                names,
                title=f"{name}: purity {purity_nmi(analysis, name)}",
            )
        )
    figure(
        plots.plot_utilisation(
            out / "utilisation.png",
            {name: _metrics(analysis, name)["utilisation"] for name in records},
            title=f"{task or run.path.name}: expert utilisation",
        )
    )

    # -- overlay videos ----------------------------------------------------------------------------
    analysis["videos"] = []
    if disturbed is not None:
        seed = analysis["eval"]["seed"] if analysis["eval"] else 0
        analysis["videos"] = overlay_videos(
            policy,
            task,
            out,
            episodes=video_episodes,
            disturbed=disturbed,
            seed=seed,
            max_steps=max_episode_steps,
            workers=workers,
        )
    analysis["figures"] = figures
    analysis["out"] = str(out)
    with atomic_path(out / "analysis.json") as tmp:
        tmp.write_text(json.dumps(analysis, indent=2) + "\n")
    return analysis


def _metrics(analysis: dict, name: str) -> dict:
    return analysis["demos"] if name == "demos" else analysis["eval"]["conditions"][name]


def purity_nmi(analysis: dict, name: str) -> str:
    m = _metrics(analysis, name)
    return f"{m['purity']:.2f}, NMI {m['nmi']:.2f}"


def format_summary(analysis: dict) -> str:
    lines = [
        f"{analysis['task'] or analysis['run']}: {analysis['num_experts']} experts, top-{analysis['top_k']}, "
        f"{analysis['checkpoint']} checkpoint",
        f"  {'record':28s} {'calls':>7s} {'purity':>7s} {'(chance)':>8s} {'NMI':>6s} {'entropy':>8s} "
        f"{'experts':>8s} {'success':>8s}",
    ]
    names = ["demos", *((analysis["eval"] or {}).get("conditions") or {})]
    for name in names:
        m = _metrics(analysis, name)
        success = m.get("success_rate")
        lines.append(
            f"  {name:28s} {m['calls']:7d} {m['purity']:7.3f} {m['purity_chance']:8.3f} {m['nmi']:6.3f} "
            f"{m['mean_entropy']:8.3f} "
            f"{m['experts_used']:8d} {'-' if success is None else f'{success:.0%}':>8s}"
        )
    if analysis["eval"] is None:
        lines.append("  (no evaluation folder with routing.npz; demos only)")
    return "\n".join(lines)
