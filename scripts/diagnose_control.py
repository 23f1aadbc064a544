"""Why a commanded subtask order fails: per episode of oracle-controlled rollouts, where the end
effector goes, which experts act, and how far the scene lies from the forced subtask's demos.

    python scripts/diagnose_control.py --run RUN --order red_cube,green_cube --order green_cube,red_cube
        [--expert-choice shares masked] [--episodes 10] [--workers 1] [--checkpoint latest]
        [--data DEMOS.hdf5] [--max-episode-steps N] [--out RUN/diagnosis]

The routing records of `moedp control` hold no observations, so the episodes are rolled out
again, through the same code (`evaluate` with the oracle, task failure off, the run's sampler and
the same evaluation seeds, so with DDIM they are the same episodes: a `RUN/control/...` result
of the same settings is compared episode by episode). The oracle is subclassed only to record
the observation and the commanded subtask at each policy call. Per call it computes:

- eef_distance: |object - gripper| of the commanded subtask's object (the obs slot
  `<object>_to_robot0_eef_pos`; NaN for a subtask that names no movable object);
- routing: the experts used (the override) and the free router's top-k on the same observation
  (`probs`, which the router still computes under the override), and the skill-map phase of the
  free router's top-1 expert;
- nearest-neighbour distances, in the policy's normalised units ([-1, 1] per dimension over the
  demos), from the observation to every demo step labelled with the commanded subtask: over all
  object slots, the commanded object's slots only, the other objects' slots only, and over the
  whole low-dim input; also over all object slots to demo steps of any subtask.
  (The latest observation step, the one routing is recorded at; the policy sees it with the
  step before.)

Writes OUT/diagnosis.json (every call of every episode, summaries), OUT/table.md and one plot
per expert choice, OUT/distance-<choice>.png (rows: eef distance, object-slot NN distance; one
column per order; one line per episode).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from moedp.control.oracle import OracleController
from moedp.control.order import EXPERT_CHOICES, parse_order
from moedp.control.rollout import control_report
from moedp.evaluation.loop import evaluate
from moedp.run_folder import CONTROL_FILE, LATEST, RunFolder
from moedp.run_folder.loader import load_run_policy
from moedp.skills.build import load_or_build_skill_map
from moedp.skills.demo_space import (
    OBJECT_KEY,
    demo_steps,
    flat_input,
    nearest,
    object_feature_columns,
    object_slots,
    subtask_object,
    to_eef,
)


class RecordingOracle(OracleController):
    """The oracle, unchanged, that also keeps what it saw and chose at every policy call."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls: dict[int, list[dict]] = {}  # episode index -> calls in order

    def choose(self, env_index, obs, info):
        command = super().choose(env_index, obs, info)
        self.calls.setdefault(info["episode_index"], []).append(
            {
                "step": int(info["step"]),
                "obs": {k: np.array(v, dtype=np.float64) for k, v in obs.items()},
                "subtask_index": int(info["subtask_index"]),
                "grasped": info.get("grasped_object"),
                "commanded": None if command is None else command.subtask,
            }
        )
        return command


# --- one (order, expert choice) ------------------------------------------------------------------
def diagnose(policy, skills, task: str, order_text: str, choice: str, args, demos, slots, movables) -> dict:
    names = list(skills.subtask_names)
    order = parse_order(order_text, names)
    oracle = RecordingOracle(skills, order, policy.config.moe.top_k, expert_choice=choice, policy=policy)
    result = evaluate(
        policy,
        task,
        episodes=args.episodes,
        workers=args.workers,
        sampler=args.sampler,
        num_inference_steps=args.num_inference_steps,
        max_steps=args.max_episode_steps,
        controller=oracle,
        task_failure=False,
        progress=False,
    )
    order_names = [names[i] for i in order]
    report = control_report(result.episodes, order_names, oracle)
    features, label, by_subtask = demos
    try:
        columns = object_feature_columns(policy)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    k = policy.config.moe.top_k
    episodes = []
    for record, judged in zip(result.episodes, report["episodes"]):
        calls, routing = oracle.calls.get(record["index"], []), record["routing"]
        inputs = flat_input(
            policy, {key: np.stack([c["obs"][key] for c in calls]) for key in policy.config.encoder.lowdim}
        )
        rows = []
        for i, call in enumerate(calls):
            s = call["commanded"]
            obj = subtask_object(names[s], movables) if s is not None else None
            free = np.argsort(-routing["probs"][i])[:k]
            used = routing["indices"][i][routing["weights"][i] > 0]
            row = {
                "step": call["step"],
                "commanded": None if s is None else names[s],
                "object": obj,
                "eef_distance": to_eef(call["obs"][OBJECT_KEY], obj, slots),
                "eef_distance_to": {m: to_eef(call["obs"][OBJECT_KEY], m, slots) for m in movables},
                "grasped": call["grasped"],
                "experts_used": used.tolist(),
                "free_router_topk": free.tolist(),
                "free_router_phase": skills.phase_of(int(free[0])),
                "nn_object_any_subtask": float(nearest(inputs[i : i + 1, columns], features[:, columns])[0]),
            }
            if s is not None:
                ref = features[by_subtask[s]]
                own = [columns.start + int(j) for j in slots[obj].columns] if obj else []
                other = [c for c in range(columns.start, columns.stop) if c not in own]
                row |= {
                    "nn_object": float(nearest(inputs[i : i + 1, columns], ref[:, columns])[0]),
                    "nn_commanded_object": float(nearest(inputs[i : i + 1, own], ref[:, own])[0])
                    if own
                    else None,
                    "nn_other_objects": float(nearest(inputs[i : i + 1, other], ref[:, other])[0]),
                    "nn_input": float(nearest(inputs[i : i + 1], ref)[0]),
                }
            rows.append(row)
        episodes.append(
            {
                "index": record["index"],
                "seed": record["seed"],
                "success": judged["success"],
                "completion_order": judged["completion_order"],
                "steps": record["steps"],
                "subtask_done_steps": record["subtask_done_steps"],
                "calls": rows,
            }
        )
    same = compare_with_control_run(args.run, order, choice, report)
    return {
        "order": order_names,
        "expert_choice": choice,
        "successes": report["summary"]["successes"],
        "episodes_run": len(episodes),
        "matches_control_run": same,
        "phases": phase_summary(episodes, order_names),
        "episodes": episodes,
    }


def compare_with_control_run(run: Path, order: list[int], choice: str, report: dict) -> bool | None:
    """Whether `moedp control`'s result of this order and choice (if any) had the same per-episode
    outcome and subtask times; None when there is none to compare with."""
    name = "oracle-" + "-".join(str(i + 1) for i in order) + ("" if choice == "shares" else f"-{choice}")
    path = RunFolder(run).control_dir(name) / CONTROL_FILE
    if not path.is_file():
        return None
    earlier = json.loads(path.read_text())["episodes"]
    return [(e["success"], e["subtask_done_steps"]) for e in earlier] == [
        (e["success"], e["subtask_done_steps"]) for e in report["episodes"]
    ]


def phase_summary(episodes: list[dict], order: list[str]) -> list[dict]:
    """Per commanded subtask, over all episodes' calls while it was commanded: how many episodes
    got it done, the closest the gripper came to its object (median over episodes), median NN
    distances, and how often the free router agreed with the override."""
    out = []
    for name in order:
        per_episode = [[c for c in e["calls"] if c["commanded"] == name] for e in episodes]
        calls = [c for cs in per_episode for c in cs]
        if not calls:
            out.append({"subtask": name, "episodes_commanded": 0})
            continue
        closest = [min(c["eef_distance"] for c in cs) for cs in per_episode if cs]
        others = [
            min((d for c in cs for m, d in c["eef_distance_to"].items() if m != c["object"]), default=np.nan)
            for cs in per_episode
            if cs
        ]
        grasped = _count(next((c["grasped"] for c in cs if c["grasped"]), None) for cs in per_episode if cs)
        done = sum(
            e["subtask_done_steps"].get(name) is not None for e, cs in zip(episodes, per_episode) if cs
        )
        out.append(
            {
                "subtask": name,
                "episodes_commanded": sum(bool(cs) for cs in per_episode),
                "episodes_done": done,
                "calls": len(calls),
                "closest_eef_distance_median": float(np.nanmedian(closest)),
                "closest_eef_distance_other_objects_median": float(np.nanmedian(others)) if others else None,
                # episodes by the first object held while this subtask was commanded
                "first_grasped": grasped,
                "nn_object_median": median(calls, "nn_object"),
                "nn_commanded_object_median": median(calls, "nn_commanded_object"),
                "nn_other_objects_median": median(calls, "nn_other_objects"),
                "nn_input_median": median(calls, "nn_input"),
                "nn_object_any_subtask_median": median(calls, "nn_object_any_subtask"),
                "free_router_phase_agrees": float(np.mean([c["free_router_phase"] == name for c in calls])),
                "free_router_overlaps_override": float(
                    np.mean([bool(set(c["free_router_topk"]) & set(c["experts_used"])) for c in calls])
                ),
                "free_router_phases": dict(
                    sorted(_count(c["free_router_phase"] for c in calls).items(), key=lambda kv: -kv[1])
                ),
            }
        )
    return out


def median(calls: list[dict], key: str) -> float | None:
    values = [c[key] for c in calls if c.get(key) is not None]
    return float(np.nanmedian(values)) if values else None


def _count(values) -> dict:
    counts: dict = {}
    for v in values:
        counts[str(v)] = counts.get(str(v), 0) + 1
    return counts


# --- outputs -----------------------------------------------------------------------------------
def markdown_table(diagnoses: list[dict]) -> str:
    """One row per (order, expert choice, commanded subtask): the figures of `phase_summary`."""
    header = (
        "| order | expert choice | success | commanded subtask | done | closest gripper-commanded object "
        "(cm) | closest gripper-other object (cm) | first object held | NN object slots | NN commanded "
        "object | NN other objects | NN object slots, any subtask | free router's top-1 in this phase | free "
        "top-k meets forced |"
    )
    lines = [header, "|" + " --- |" * 14]

    def cell(value, scale=1.0, fmt="{:.2f}") -> str:
        return "-" if value is None or value != value else fmt.format(scale * value)  # None / NaN: no value

    for d in diagnoses:
        for p in d["phases"]:
            if not p.get("episodes_commanded"):
                continue
            held = ", ".join(f"{'nothing' if k == 'None' else k} {v}" for k, v in p["first_grasped"].items())
            lines.append(
                f"| {' > '.join(d['order'])} | {d['expert_choice']} | {d['successes']}/{d['episodes_run']} | "
                f"{p['subtask']} | {p['episodes_done']}/{p['episodes_commanded']} | "
                f"{cell(p['closest_eef_distance_median'], 100, '{:.1f}')} | "
                f"{cell(p['closest_eef_distance_other_objects_median'], 100, '{:.1f}')} | {held} | "
                f"{cell(p['nn_object_median'])} | {cell(p['nn_commanded_object_median'])} | "
                f"{cell(p['nn_other_objects_median'])} | {cell(p['nn_object_any_subtask_median'])} | "
                f"{cell(p['free_router_phase_agrees'], 100, '{:.0f} %')} | "
                f"{cell(p['free_router_overlaps_override'], 100, '{:.0f} %')} |"
            )
    return "\n".join(lines) + "\n"


def plot(diagnoses: list[dict], choice: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = [d for d in diagnoses if d["expert_choice"] == choice]
    names = sorted({n for d in chosen for n in d["order"]}, key=lambda n: chosen[0]["order"].index(n))
    colours = dict(zip(names, plt.get_cmap("tab10").colors))
    fig, axes = plt.subplots(
        2, len(chosen), figsize=(6 * len(chosen), 6.5), squeeze=False, sharex=True, sharey="row"
    )
    for col, d in enumerate(chosen):
        for e in d["episodes"]:
            steps = np.array([c["step"] for c in e["calls"]])
            for row, key in enumerate(("eef_distance", "nn_object")):
                values = np.array([np.nan if c.get(key) is None else c[key] for c in e["calls"]], dtype=float)
                if key == "eef_distance":
                    values = 100 * values
                ax = axes[row, col]
                ax.plot(steps, values, color="0.6", lw=0.8, zorder=1)
                for name in names:
                    mask = np.array([c["commanded"] == name for c in e["calls"]])
                    ax.scatter(
                        steps[mask],
                        values[mask],
                        s=6,
                        color=colours[name],
                        zorder=2,
                        label=name if e is d["episodes"][0] else None,
                    )
        half = len(d["order"]) // 2
        title = " > ".join(d["order"][:half]) + " >\n" + " > ".join(d["order"][half:])
        axes[0, col].set_title(
            f"{title}\n{choice}: {d['successes']}/{d['episodes_run']} in order", fontsize=8
        )
        axes[0, col].set_ylabel("gripper to commanded object (cm)")
        axes[1, col].set_ylabel("NN distance, object slots\n(normalised, to the subtask's demo steps)")
        axes[1, col].set_xlabel("env step")
        axes[1, col].set_yscale("log")  # a tipped cube's quaternion slots put single calls 10-50x further out
    axes[0, 0].legend(fontsize=7, markerscale=2, title="commanded", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", type=Path, required=True, help="a trained MoE-DP run folder")
    parser.add_argument("--order", action="append", required=True, help="a commanded order (repeatable)")
    parser.add_argument("--expert-choice", nargs="+", default=["shares", "masked"], choices=EXPERT_CHOICES)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--checkpoint", default=LATEST, help="as scripts/experiments.py control: the final weights"
    )
    parser.add_argument("--data", type=Path, help="the demos (default: the run's training dataset)")
    parser.add_argument("--sampler")
    parser.add_argument("--num-inference-steps", type=int)
    parser.add_argument("--max-episode-steps", type=int)
    parser.add_argument("--out", type=Path, help="default RUN/diagnosis")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    run = RunFolder(args.run)
    config = run.read_config()
    task = config["task"]
    eval_settings = config.get("eval") or {}
    args.sampler = args.sampler or eval_settings.get("sampler")
    args.num_inference_steps = args.num_inference_steps or eval_settings.get("num_inference_steps")
    policy, checkpoint = load_run_policy(run.path, args.checkpoint)
    skills = load_or_build_skill_map(run.path, checkpoint)
    data = args.data or (config.get("data") or {}).get("dataset")
    if data is None:
        raise SystemExit("--data: the run's config names no dataset; give the demos' hdf5")
    demos = demo_steps(policy, data, len(skills.subtask_names))
    slots, movables = object_slots(task)
    out = args.out or run.path / "diagnosis"
    out.mkdir(parents=True, exist_ok=True)
    diagnoses = []
    for choice in args.expert_choice:
        for order in args.order:
            d = diagnose(policy, skills, task, order, choice, args, demos, slots, movables)
            print(
                f"{task} {' > '.join(d['order'])} {choice}: {d['successes']}/{d['episodes_run']} "
                f"(same as the control run: {d['matches_control_run']})",
                flush=True,
            )
            diagnoses.append(d)
    (out / "diagnosis.json").write_text(
        json.dumps(
            {
                "run": str(run.path),
                "checkpoint": checkpoint,
                "task": task,
                "data": str(data),
                "diagnoses": diagnoses,
            },
            indent=1,
        )
        + "\n"
    )
    (out / "table.md").write_text(markdown_table(diagnoses))
    for choice in args.expert_choice:
        plot(diagnoses, choice, out / f"distance-{choice}.png")
    print((out / "table.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
