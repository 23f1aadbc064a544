"""`moedp analyze`: skill-decomposition analysis of an MoE-DP run (paper Sec. IV-E).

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

import argparse
import json
from pathlib import Path

FORMAT = "moedp-analysis/1"
DEFAULT_TIMELINES = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from moedp.analysis.skills import DEFAULT_SHARE_THRESHOLD

    parser.add_argument("--run", type=Path, required=True, help="MoE-DP run folder written by `moedp train`")
    parser.add_argument("--eval", type=Path, default=None,
                        help="evaluation folder (eval.json + routing.npz); default: the newest under RUN/eval")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default RUN/analysis)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier analysis in that folder (default: refuse)")
    parser.add_argument("--checkpoint", choices=("best", "latest"), default=None,
                        help="policy used on the demos and for videos (default: best if the run has one, else latest)")
    parser.add_argument("--timelines", type=int, default=DEFAULT_TIMELINES,
                        help=f"timeline PNGs per record: the first K demos and K episodes per condition (default {DEFAULT_TIMELINES})")
    parser.add_argument("--share-threshold", type=float, default=DEFAULT_SHARE_THRESHOLD,
                        help=f"skill map: keep experts with at least this share of a subtask (default {DEFAULT_SHARE_THRESHOLD})")
    parser.add_argument("--video", action="store_true", help="also re-run episodes and write overlay videos")
    parser.add_argument("--video-episodes", type=int, default=1, help="overlay videos to write (episodes 0..K-1)")
    parser.add_argument("--video-condition", default=None,
                        help="disturbed condition shown beside nominal, e.g. disturbed:red_cube (default: the first)")
    parser.add_argument("--max-steps", type=int, default=None, help="cut the video episodes after this many env steps")
    parser.add_argument("--workers", type=int, default=2, help="env workers for the video episodes (default 2)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")


def run(args: argparse.Namespace) -> int:
    import torch

    from moedp.analysis.runs import AnalysisError
    from moedp.data.hdf5 import DatasetError
    from moedp.evaluate import EvalError
    from moedp.policy.checkpoint import CheckpointError

    torch.set_num_threads(args.threads)
    try:
        analysis = analyze(args)
    except (AnalysisError, CheckpointError, DatasetError, EvalError, FileNotFoundError) as err:
        print(f"moedp analyze: error: {err}")
        return 1
    for warning in analysis["warnings"]:
        print(f"moedp analyze: warning: {warning}")
    print(format_summary(analysis))
    print(f"wrote {analysis['out']}/analysis.json, {len(analysis['figures'])} figures"
          + (f", {len(analysis['videos'])} videos" if analysis["videos"] else ""))
    return 0


def analyze(args: argparse.Namespace) -> dict:
    import numpy as np

    from moedp.analysis import plots
    from moedp.analysis.demos import route_demos, run_dataset
    from moedp.analysis.evaluations import episode_record, latest_evaluation, load_evaluation
    from moedp.analysis.metrics import co_occurrence, summarize
    from moedp.analysis.runs import AnalysisError, load_run_policy, read_run_config
    from moedp.analysis.skills import SKILL_MAP_FILE, skill_map_from_counts
    from moedp.cli import refuse_existing

    for option, value in (("--timelines", args.timelines), ("--video-episodes", args.video_episodes)):
        if value < 0:
            raise AnalysisError(f"{option} must be >= 0, got {value}")
    if not 0 <= args.share_threshold <= 1:
        raise AnalysisError(f"--share-threshold must be in [0, 1], got {args.share_threshold}")
    if args.video_condition is not None and not args.video_condition.startswith("disturbed:"):
        raise AnalysisError(f"--video-condition {args.video_condition!r}: expected a disturbed condition, "
                            f"e.g. disturbed:red_cube (nominal is always the left panel)")
    out = args.out or args.run / "analysis"
    refuse_existing(out / "analysis.json", args.overwrite, AnalysisError, "--out DIR")
    run_config = read_run_config(args.run)
    policy, checkpoint = load_run_policy(args.run, args.checkpoint)  # refuses DP runs
    out.mkdir(parents=True, exist_ok=True)
    task = run_config.get("task")
    figures: list[str] = []

    def figure(path: Path) -> None:
        figures.append(path.name)

    # -- demonstrations ----------------------------------------------------------------------------
    dataset, key_map, demo_names = run_dataset(args.run)
    demos = route_demos(policy, dataset, key_map, demo_names)
    names, s = demos.subtask_names, len(demos.subtask_names)
    demo_record = demos.record()
    records = {"demos": demo_record}
    used = np.unique(demos.subtask)
    warnings = []
    if len(used) < 2:
        warnings.append(f"{dataset}: every demo step has one subtask label "
                        f"({names[int(used[0])] if len(used) else 'none'!r}), so purity and NMI are 1 by construction "
                        "and the skill map is trivial; label subtasks (moedp collect, MimicGen term signals, "
                        "LeRobot data.subtask_column)")
    analysis = {"format": FORMAT, "run": str(args.run), "task": task, "checkpoint": checkpoint,
                "num_experts": policy.moe.num_experts, "top_k": policy.moe.top_k, "subtask_names": names,
                "warnings": warnings,
                "demos": {"dataset": str(dataset), "demos": len(demos.demo_names), **summarize(demo_record, s)}}
    for i in range(min(args.timelines, len(demos.demo_names))):
        ep = demos.episode(i)
        figure(plots.plot_timeline(out / f"timeline_demo_{i}.png", ep["probs"], ep["subtask"], names,
                                   title=f"{demos.demo_names[i]} (demonstration, {checkpoint} policy)"))

    counts = co_occurrence(demo_record.dominant, demo_record.subtask, demo_record.num_experts, s)
    skills = skill_map_from_counts(counts, names, args.share_threshold, task=task, source="demos",
                                   checkpoint=checkpoint)
    skills.save(args.run / SKILL_MAP_FILE)
    skills.save(out / SKILL_MAP_FILE)
    analysis["skill_map"] = str(args.run / SKILL_MAP_FILE)

    # -- an evaluation ----------------------------------------------------------------------------
    eval_dir = args.eval or latest_evaluation(args.run)
    analysis["eval"] = None
    if eval_dir is not None:
        evaluation = load_evaluation(eval_dir)
        if evaluation.subtask_names != names:
            raise AnalysisError(f"--eval {eval_dir}: subtask_names {evaluation.subtask_names} differ from the "
                                f"dataset's {names}; is it an evaluation of this run's task?")
        summary = evaluation.meta.get("summary", {})
        conditions = {}
        for condition in evaluation.conditions:
            record = evaluation.record(condition)
            if record is None:
                continue
            records[condition] = record
            conditions[condition] = {"episodes": len(evaluation.condition_episodes(condition)),
                                     "success_rate": summary.get(condition, {}).get("success_rate"),
                                     **summarize(record, s)}
            for episode in evaluation.condition_episodes(condition)[: args.timelines]:
                routing = episode["routing"]
                if not len(routing["steps"]):
                    continue
                outcome = "success" if episode["success"] else (episode.get("failure") or "fail")
                name = f"timeline_{condition.replace(':', '-')}_ep{episode['episode']}.png"
                figure(plots.plot_timeline(
                    out / name, routing["probs"], routing["subtask"], names, steps=routing["steps"],
                    end_step=episode["steps"], overridden=routing["overridden"],
                    dominant=episode_record(routing).dominant,
                    disturbance_step=episode.get("disturbance_step") if episode.get("disturbance_fired") else None,
                    title=f"{condition} episode {episode['episode']} ({outcome})"))
        analysis["eval"] = {"dir": str(eval_dir), "seed": evaluation.meta.get("settings", {}).get("seed", 0),
                            "conditions": conditions}

    for name, record in records.items():
        counts = co_occurrence(record.dominant, record.subtask, record.num_experts, s)
        figure(plots.plot_co_occurrence(out / f"co_occurrence_{name.replace(':', '-')}.png", counts, names,
                                        title=f"{name}: purity {purity_nmi(analysis, name)}"))
    figure(plots.plot_utilisation(out / "utilisation.png",
                                  {name: _metrics(analysis, name)["utilisation"] for name in records},
                                  title=f"{task or args.run.name}: expert utilisation"))

    # -- overlay videos ----------------------------------------------------------------------------
    analysis["videos"] = []
    if args.video and args.video_episodes:
        from moedp.analysis.overlay import overlay_videos

        if not task:
            raise AnalysisError(f"{args.run / 'config.json'}: no task; --video needs a simulation task")
        seed = analysis["eval"]["seed"] if analysis["eval"] else 0
        analysis["videos"] = overlay_videos(policy, task, out, episodes=args.video_episodes,
                                            disturbed=args.video_condition, seed=seed,
                                            max_steps=args.max_steps, workers=args.workers)
    analysis["figures"] = figures
    analysis["out"] = str(out)
    from moedp.atomic import atomic_path

    with atomic_path(out / "analysis.json") as tmp:
        tmp.write_text(json.dumps(analysis, indent=2) + "\n")
    return analysis


def _metrics(analysis: dict, name: str) -> dict:
    return analysis["demos"] if name == "demos" else analysis["eval"]["conditions"][name]


def purity_nmi(analysis: dict, name: str) -> str:
    m = _metrics(analysis, name)
    return f"{m['purity']:.2f}, NMI {m['nmi']:.2f}"


def format_summary(analysis: dict) -> str:
    lines = [f"{analysis['task'] or analysis['run']}: {analysis['num_experts']} experts, top-{analysis['top_k']}, "
             f"{analysis['checkpoint']} checkpoint",
             f"  {'record':28s} {'calls':>7s} {'purity':>7s} {'(chance)':>8s} {'NMI':>6s} {'entropy':>8s} "
             f"{'experts':>8s} {'success':>8s}"]
    names = ["demos", *((analysis["eval"] or {}).get("conditions") or {})]
    for name in names:
        m = _metrics(analysis, name)
        success = m.get("success_rate")
        lines.append(f"  {name:28s} {m['calls']:7d} {m['purity']:7.3f} {m['purity_chance']:8.3f} {m['nmi']:6.3f} "
                     f"{m['mean_entropy']:8.3f} "
                     f"{m['experts_used']:8d} {'-' if success is None else f'{success:.0%}':>8s}")
    if analysis["eval"] is None:
        lines.append("  (no evaluation folder with routing.npz; demos only)")
    return "\n".join(lines)
