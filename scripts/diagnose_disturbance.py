"""What a policy does after the disturbance: once the grasped object is put back where it started,
does the gripper go back for it, or carry on as if it still held it?

    python scripts/diagnose_disturbance.py --run RUN [--run RUN ...] --object red_cube
        [--episodes 50] [--seed 0] [--workers 1] [--checkpoint latest] [--target container]
        [--out DIR]

Each run's disturbed episodes are rolled out again through `evaluate` (the run's sampler, the
same evaluation seed as `moedp eval`, so with DDIM they are the same episodes as its eval/final;
checked episode by episode where that exists). A recorder sits in the controller hook: it keeps
the observation and the simulator's info at every policy call and never overrides the router.

Per episode where the disturbance fired, from the firing step on:
- outcome: placed again (the run's "recovered"), re-grasped but not placed, never re-grasped;
- what the gripper did until it re-grasped the object (or to the end):
  to_target_empty, it came within --target-radius (xy) of the place target (--target, a fixture)
  holding nothing, i.e. it carried on as if it still held the object; reopened, its fingers opened
  again (gap above --open-gap); the closest it came to the object (state policies only: the gap
  is read from obs["object"]);
- for an MoE-DP run, the subtask phase (skill map) of the router's top-1 expert at each call of
  that window, counted; and on a state policy, how far the scene lies from the demos: the
  nearest-neighbour distance (normalised low-dim input) of each call to the demo steps of the
  interrupted pick subtask, beside the same distance before the disturbance (a stage the policy
  has seen).

"same as eval/final" compares outcomes and subtask times with the run's eval/final: kept weights
are float16, so an episode can diverge from the one the float32 weights played.

Writes OUT/diagnosis.json (per episode, with the gripper's distance to the target at each call
after the disturbance), OUT/table.md and OUT/after_disturbance.png (that distance, one line per
episode, coloured by outcome); prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from moedp import sim
from moedp.evaluation.loop import evaluate
from moedp.evaluation.records import EVAL_FILE
from moedp.policy import DiffusionPolicy
from moedp.run_folder import LATEST, RunFolder
from moedp.skills.build import load_or_build_skill_map
from moedp.skills.demo_space import (
    demo_steps,
    flat_input,
    nearest,
    object_feature_columns,
    object_slots,
    to_eef,
)

EEF, GRIPPER, OBJECT = "robot0_eef_pos", "robot0_gripper_qpos", "object"


class Recorder:
    """The controller hook, never overriding: keeps what the policy saw at every call."""

    def __init__(self):
        self.calls: dict[int, list[dict]] = {}  # episode index -> calls in order

    def reset(self, env_index, info):
        pass

    def override(self, env_index, obs, info):
        self.calls.setdefault(info["episode_index"], []).append(
            {
                "step": int(info["step"]),
                "obs": {k: np.array(v, dtype=np.float64) for k, v in obs.items()},
                "subtask_index": int(info["subtask_index"]),
                "grasped": info.get("grasped_object"),
            }
        )
        return None


def target_position(task: str, target: str) -> np.ndarray:
    env = sim.make_env(task)
    try:
        env.reset(seed=0)
        return np.array(env.world.pos(target), dtype=np.float64)  # a fixture: the same every episode
    finally:
        env.close()


def gripper_gap(obs: dict) -> float:
    q = obs[GRIPPER]
    return float(abs(q[0]) + abs(q[-1]))


def episode_figures(record, calls, routing, args, context) -> dict:
    """The post-disturbance figures of one fired episode (see the module docstring)."""
    obj = args.object
    fired = record["disturbance_step"]
    done = record["subtask_done_steps"]
    place = context["place_subtask"]
    after = [i for i, c in enumerate(calls) if c["step"] >= fired]
    regrasp = next((i for i in after if calls[i]["grasped"] == obj), None)
    window = [i for i in after if regrasp is None or i < regrasp]
    # the interrupted pick before the disturbance: a stage the policy has seen
    pick_index = context["pick_index"]
    picking = [i for i, c in enumerate(calls) if c["step"] < fired and c["subtask_index"] == pick_index]
    target_xy = context["target"][:2]
    empty_near_target = [
        i
        for i in window
        if calls[i]["grasped"] is None
        and np.linalg.norm(calls[i]["obs"][EEF][:2] - target_xy) < args.target_radius
    ]
    out = {
        "index": record["index"],
        "seed": record["seed"],
        "success": record["success"],
        "fired_step": fired,
        "outcome": "placed again"
        if done.get(place) is not None and done[place] > fired
        else ("re-grasped" if regrasp is not None else "never re-grasped"),
        "regrasp_step": calls[regrasp]["step"] if regrasp is not None else None,
        "steps_to_regrasp": calls[regrasp]["step"] - fired if regrasp is not None else None,
        "to_target_empty": bool(empty_near_target),
        "reopened": any(gripper_gap(calls[i]["obs"]) > args.open_gap for i in window),
        "window_calls": len(window),
        # every call from the firing on: steps since it fired, gripper-to-target distance (xy, m)
        "trace_steps": [calls[i]["step"] - fired for i in after],
        "trace_target_xy": [float(np.linalg.norm(calls[i]["obs"][EEF][:2] - target_xy)) for i in after],
    }
    if OBJECT in calls[0]["obs"]:
        out["closest_to_object_cm"] = 100 * min(
            (to_eef(calls[i]["obs"][OBJECT], obj, context["slots"]) for i in window), default=float("nan")
        )
    if routing is not None and "probs" in routing and context["skills"] is not None:
        top1 = np.argmax(routing["probs"], axis=1)
        out["router_phases"] = dict(Counter(str(context["skills"].phase_of(int(top1[i]))) for i in window))
        out["router_phases_before"] = dict(
            Counter(str(context["skills"].phase_of(int(top1[i]))) for i in picking)
        )
    if context["demos"] is not None:
        features, _, by_subtask = context["demos"]
        pick = features[by_subtask[pick_index]]
        lowdim = context["policy"].config.encoder.lowdim
        inputs = flat_input(context["policy"], {k: np.stack([c["obs"][k] for c in calls]) for k in lowdim})
        cols = object_feature_columns(context["policy"])
        for name, rows in (("after", window), ("before", picking)):
            out[f"nn_pick_{name}"] = float(np.median(nearest(inputs[rows], pick))) if rows else None
            out[f"nn_pick_{name}_objects"] = (
                float(np.median(nearest(inputs[rows][:, cols], pick[:, cols]))) if rows else None
            )
    return out


def diagnose_run(path: Path, args) -> dict:
    run = RunFolder(path)
    config = run.read_config()
    task = config["task"]
    eval_settings = config.get("eval") or {}
    checkpoint, policy_dir = run.resolve_checkpoint(args.checkpoint)
    policy = DiffusionPolicy.from_pretrained(policy_dir)
    moe = policy.moe is not None
    skills = load_or_build_skill_map(run.path, checkpoint) if moe else None
    recorder = Recorder()
    condition = f"disturbed:{args.object}"
    result = evaluate(
        policy,
        task,
        episodes=args.episodes,
        conditions=(condition,),
        workers=args.workers,
        sampler=eval_settings.get("sampler"),
        num_inference_steps=eval_settings.get("num_inference_steps"),
        seed=args.seed,
        controller=recorder,
        progress=False,
    )
    names = list(result.subtask_names)
    pick = next(n for n in names if n.startswith("pick") and args.object in n)
    place = next(n for n in names if n.startswith("place") and args.object in n)
    slots, _ = object_slots(task)
    demos = None
    if not policy.config.encoder.cameras and OBJECT in policy.config.encoder.lowdim:
        data = args.data or (config.get("data") or {}).get("dataset")
        if data is not None and Path(data).is_file():
            demos = demo_steps(policy, data, len(names))
    context = {
        "place_subtask": place,
        "pick_index": names.index(pick),
        "target": target_position(task, args.target),
        "slots": slots,
        "skills": skills,
        "policy": policy,
        "demos": demos,
    }
    episodes = [
        episode_figures(r, recorder.calls[r["index"]], r.get("routing"), args, context)
        for r in result.episodes
        if r["disturbance_fired"]
    ]
    return {
        "run": str(run.path),
        "label": args.labels.get(str(path), f"{config['method']} seed {config.get('seed')}"),
        "checkpoint": checkpoint,
        "condition": condition,
        "episodes": len(result.episodes),
        "successes": sum(r["success"] for r in result.episodes),
        "fired": len(episodes),
        "same_as_eval_final": same_as_final(run, condition, result.episodes),
        "fired_episodes": episodes,
    }


def same_as_final(run: RunFolder, condition: str, episodes: list[dict]) -> bool | None:
    """Whether the run's eval/final had the same outcome and subtask times in this condition's
    episodes (None: no eval/final of it)."""
    path = run.eval_root / "final" / EVAL_FILE
    if not path.is_file():
        return None
    earlier = [e for e in json.loads(path.read_text())["episodes"] if e["condition"] == condition]
    if len(earlier) < len(episodes):
        return None
    return [(e["success"], e["subtask_done_steps"]) for e in earlier[: len(episodes)]] == [
        (e["success"], e["subtask_done_steps"]) for e in episodes
    ]


def _share(episodes: list[dict], key: str, value=True) -> str:
    return f"{sum(e[key] == value for e in episodes)}/{len(episodes)}"


def _phases(episodes: list[dict], key: str) -> str:
    total = Counter()
    for e in episodes:
        total.update(e.get(key, {}))
    calls = sum(total.values())
    if not calls:
        return "-"
    return ", ".join(f"{k} {100 * v / calls:.0f} %" for k, v in total.most_common(3))


def _median(episodes: list[dict], key: str, fmt: str = "{:.2f}") -> str:
    values = [e[key] for e in episodes if e.get(key) is not None and e[key] == e[key]]
    return fmt.format(float(np.median(values))) if values else "-"


def markdown_table(diagnoses: list[dict]) -> str:
    lines = [
        "| run | success | fired | placed again | re-grasped, not placed | never re-grasped | "
        "steps to re-grasp (median) | to the target empty | reopened | closest to the object (cm, median) | "
        "router top-1 phase, picking before / after (calls) | NN to the pick demos, before / after "
        "(median) | the same, object slots only | same as eval/final |",
        "|" + " --- |" * 14,
    ]
    for d in diagnoses:
        e = d["fired_episodes"]
        lines.append(
            f"| {d['label']} | {d['successes']}/{d['episodes']} | {d['fired']} | "
            f"{_share(e, 'outcome', 'placed again')} | {_share(e, 'outcome', 're-grasped')} | "
            f"{_share(e, 'outcome', 'never re-grasped')} | {_median(e, 'steps_to_regrasp', '{:.0f}')} | "
            f"{_share(e, 'to_target_empty')} | "
            f"{_share(e, 'reopened')} | {_median(e, 'closest_to_object_cm', '{:.1f}')} | "
            f"{_phases(e, 'router_phases_before')} / {_phases(e, 'router_phases')} | "
            f"{_median(e, 'nn_pick_before')} / {_median(e, 'nn_pick_after')} | "
            f"{_median(e, 'nn_pick_before_objects')} / {_median(e, 'nn_pick_after_objects')} | "
            f"{d['same_as_eval_final']} |"
        )
    return "\n".join(lines) + "\n"


OUTCOME_COLOURS = {"placed again": "tab:green", "re-grasped": "tab:orange", "never re-grasped": "tab:red"}


def plot_traces(diagnoses: list[dict], path: Path, radius: float) -> None:
    """One panel per run: the gripper's xy distance to the place target after the disturbance, one
    line per fired episode coloured by its outcome, a dot where it re-grasped."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1, len(diagnoses), figsize=(4.2 * len(diagnoses), 3.4), sharey=True, squeeze=False
    )
    for ax, d in zip(axes[0], diagnoses):
        for e in d["fired_episodes"]:
            steps, dist = np.array(e["trace_steps"]), 100 * np.array(e["trace_target_xy"])
            ax.plot(steps, dist, color=OUTCOME_COLOURS[e["outcome"]], lw=0.7, alpha=0.6)
            if e["steps_to_regrasp"] is not None:
                k = int(np.searchsorted(steps, e["steps_to_regrasp"]))
                ax.scatter(steps[k], dist[k], s=8, color="k", zorder=3)
        ax.axhline(100 * radius, color="0.5", ls="--", lw=0.8)
        outcomes = Counter(e["outcome"] for e in d["fired_episodes"])
        ax.set_title(
            f"{d['label']}: {d['successes']}/{d['episodes']}\n"
            + ", ".join(f"{k} {outcomes[k]}" for k in OUTCOME_COLOURS),
            fontsize=8,
        )
        ax.set_xlabel("env steps after the disturbance")
    axes[0, 0].set_ylabel("gripper to the place target, xy (cm)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", type=Path, action="append", required=True, help="a run folder (repeatable)")
    parser.add_argument("--label", action="append", default=[], help="a label per --run, in order")
    parser.add_argument("--object", required=True, help="the disturbed object, e.g. red_cube")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (0: the scenes of eval/final)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--checkpoint", default=LATEST)
    parser.add_argument("--data", type=Path, help="the demos (default: each run's training dataset)")
    parser.add_argument("--target", default="container", help="the fixture the object is placed in")
    parser.add_argument("--target-radius", type=float, default=0.06, help="m, xy")
    parser.add_argument("--open-gap", type=float, default=0.06, help="finger gap (m) that counts as open")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if args.label and len(args.label) != len(args.run):
        parser.error(f"--label: {len(args.label)} given for {len(args.run)} --run")
    args.labels = {str(r): label for r, label in zip(args.run, args.label)}
    if args.out.exists():
        parser.error(f"--out {args.out}: exists; choose a new folder")
    torch.set_num_threads(1)
    diagnoses = []
    for path in args.run:
        d = diagnose_run(path, args)
        diagnoses.append(d)
        print(f"{d['label']}: {d['successes']}/{d['episodes']}, fired {d['fired']}", flush=True)
    args.out.mkdir(parents=True)
    (args.out / "diagnosis.json").write_text(
        json.dumps({"object": args.object, "runs": diagnoses}, indent=1) + "\n"
    )
    (args.out / "table.md").write_text(markdown_table(diagnoses))
    plot_traces(diagnoses, args.out / "after_disturbance.png", args.target_radius)
    print((args.out / "table.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
