"""Reading finished runs for the report: what was trained, and every evaluation of it.

A run folder (written by `moedp train`) holds config.json, summary.json, metrics.jsonl and
eval/<name>/eval.json: `epoch_NNNN` for evaluations during training (and `step_N[-...]` for a
snapshot of training step N evaluated later), `final` (or any other name) for those made
afterwards (`moedp eval --out RUN/eval/final`). Control rollouts live in
RUN/control/<name>/control.json, the skill decomposition of an MoE-DP run (`moedp analyze`) in
RUN/analysis/analysis.json.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from moedp.errors import RunFolderError
from moedp.evaluation.conditions import NOMINAL
from moedp.policy.variants import DP, MOE_DP
from moedp.run_folder import LATEST, RunFolder


class ReportError(RunFolderError):
    """A path or file the report cannot use; the message names it and what was expected."""


@dataclass
class Evaluation:
    name: str  # "epoch_0010", "final", ...
    order: tuple  # sort key: training evaluations by epoch, then the others by name
    success: dict[str, float]  # condition -> success rate
    episodes: dict[str, int]  # condition -> episodes
    # disturbed condition -> (episodes that recovered, episodes where the disturbance fired)
    recovered: dict[str, tuple[int, int]] = field(default_factory=dict)


@dataclass
class SkillScores:
    """How the router splits the demos (analysis.json's "demos" part, see `moedp analyze`)."""

    purity: float  # share of router calls whose expert's majority subtask is the call's own
    purity_chance: float  # the same for a router that ignores the observation
    nmi: float  # normalised mutual information between expert and subtask
    entropy: float  # mean routing entropy / ln(num_experts): 1 uniform, 0 one expert per call
    experts_used: int
    num_experts: int
    busiest_share: float  # the most-used expert's share of calls: 1/N balanced, near 1 collapsed


@dataclass
class Run:
    path: Path
    task: str
    method: str  # a name in moedp.policy.variants.VARIANTS
    variant: str  # the method, or for an MoE-DP run its auxiliary-loss variant: LE, L, E, N
    seed: int
    preset: str
    steps: int  # the optimiser steps the run took (summary.json)
    wall_seconds: float | None
    evaluations: list[Evaluation] = field(default_factory=list)
    losses: list[tuple[int, float]] = field(default_factory=list)  # (step, train/diffusion_loss)
    skills: SkillScores | None = None  # MoE-DP runs that `moedp analyze` has seen
    policy: dict = field(default_factory=dict)  # config.json's "policy" (sizes for parameter counts)
    adaptive: dict = field(
        default_factory=dict
    )  # config.json's "adaptive" (the in-run MoE adaptation; off: {})
    adapted: dict = field(default_factory=dict)  # summary.json's "adaptive": what that adaptation ended with
    precision: str = "fp32"  # config.json's: the arithmetic the run trained in (runs from before it: fp32)
    budget: str = ""  # the training length asked for: "28k steps", "500 epochs"

    @property
    def recipe(self) -> str:
        """What the tables group by: the preset with its precision and training length, so runs of
        one preset trained two ways (float32 28k steps, bf16 56k) are never averaged together."""
        return f"{self.preset} ({self.precision}, {self.budget})" if self.budget else self.preset

    @property
    def is_adaptive(self) -> bool:
        return self.adaptive.get("every_steps", 0) > 0

    def evaluation(self, condition: str, metric: str = "last") -> Evaluation | None:
        """The evaluation behind a metric: the run's last one of the condition, or ("max", the
        paper's metric) its best (the earliest of equals); None when none has the condition."""
        found = [e for e in self.evaluations if condition in e.success]
        if not found:
            return None
        return max(found, key=lambda e: e.success[condition]) if metric == "max" else found[-1]

    def max_success(self, condition: str) -> float | None:
        """The paper's metric: the best success rate over all evaluations of the run."""
        best = self.evaluation(condition, "max")
        return best.success[condition] if best else None

    def last_success(self, condition: str) -> float | None:
        last = self.evaluation(condition)
        return last.success[condition] if last else None

    def recovered(self, condition: str) -> tuple[int, int] | None:
        """(recovered, fired) in the run's last evaluation of the condition."""
        counts = [e.recovered.get(condition, (0, 0)) for e in self.evaluations if condition in e.success]
        return counts[-1] if counts else None

    @property
    def conditions(self) -> list[str]:
        seen: dict[str, None] = {}
        for e in self.evaluations:
            seen.update(dict.fromkeys(e.success))
        return list(seen)


@dataclass
class ControlResult:
    path: Path
    task: str
    controller: str
    order: list[str]
    successes: int
    episodes: int
    run: Path
    expert_choice: str = "shares"
    demonstrated: bool | None = None  # the order is the task's own (the demos'); None: unknown
    context: str = "real"  # what the policy was shown during a commanded subtask (`--context`)
    prefix_done: float | None = None  # mean over episodes: leading commanded subtasks done in that order
    nominal: float | None = None  # the policy's own nominal success, its run's last evaluation (`find`)


def aux_variant(moe: dict | None) -> str:
    """ "dp" without an MoE layer; else which auxiliary losses were on (paper Table V):
    LE both, L load balance only, E entropy only, N neither."""
    if moe is None:
        return DP
    load, entropy = moe.get("load_balance_weight", 0) > 0, moe.get("entropy_weight", 0) > 0
    return {(True, True): "LE", (True, False): "L", (False, True): "E", (False, False): "N"}[(load, entropy)]


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ReportError(f"{path}: not valid JSON ({err})") from None


def _evaluation(path: Path) -> Evaluation:
    data = _json(path)
    if "summary" not in data:
        raise ReportError(f"{path}: no 'summary' key; expected an eval.json written by `moedp eval`")
    name = path.parent.name
    # during training: epoch_NNNN (the trainer's), step_N[-conditions] (a snapshot of step N
    # evaluated afterwards, as the image learning curves were); then the others (final, ...) by name
    match = re.fullmatch(r"(?:epoch_|step_)(\d+)(?:-.*)?", name)
    order = (0, int(match.group(1)), name) if match else (1, 0, name)
    return Evaluation(
        name,
        order,
        success={c: float(s["success_rate"]) for c, s in data["summary"].items()},
        episodes={c: int(s["episodes"]) for c, s in data["summary"].items()},
        recovered=_recovered(data),
    )


def _recovered(data: dict) -> dict[str, tuple[int, int]]:
    """Per disturbed condition, (recovered, fired) over its episodes. Evaluations from before the
    episode records carried "recovered" are judged by the same rule from their subtask steps."""
    flags: dict[str, list[bool]] = {}
    task = None
    for e in data.get("episodes", []):
        if not e.get("disturbance_fired"):
            continue
        if "recovered" not in e:
            from moedp import sim
            from moedp.evaluation.conditions import disturbed_object
            from moedp.evaluation.records import recovered

            task = task or sim.get_task(data["task"])
            obj = disturbed_object(e["condition"])
            e = {
                **e,
                "recovered": recovered(
                    task,
                    {"fired": True, "object": obj, "step": e["disturbance_step"]},
                    e.get("subtask_done_steps") or {},
                ),
            }
        flags.setdefault(e["condition"], []).append(bool(e["recovered"]))
    return {c: (sum(f), len(f)) for c, f in flags.items()}


def _skill_scores(path: Path) -> SkillScores | None:
    if not path.is_file():
        return None
    data = _json(path)
    demos, experts = data.get("demos") or {}, data.get("num_experts")
    try:
        return SkillScores(
            purity=float(demos["purity"]),
            purity_chance=float(demos["purity_chance"]),
            nmi=float(demos["nmi"]),
            entropy=float(demos["mean_entropy_normalised"]),
            experts_used=int(demos["experts_used"]),
            num_experts=int(experts),
            busiest_share=max(map(float, demos["utilisation"])),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ReportError(
            f"{path}: no usable demos scores ({err!r}); expected an analysis.json written by `moedp analyze`"
        ) from None


def read_run(path: str | os.PathLike) -> Run:
    path = Path(path)
    folder = RunFolder(path)
    config = _json(folder.config_path)
    for key in ("task", "method", "seed", "policy"):
        if key not in config:
            raise ReportError(
                f"{folder.config_path}: no {key!r} key; expected a config written by `moedp train`"
            )
    if config["task"] is None:
        raise ReportError(f"{path}: trained without a task, so it has no simulated evaluation to report")
    summary = _json(folder.summary_path) if folder.summary_path.is_file() else {}
    evaluations = sorted(
        (_evaluation(p) for p in folder.eval_root.glob("*/eval.json")), key=lambda e: e.order
    )
    losses = []
    if folder.metrics_path.is_file():
        for line in folder.metrics_path.read_text().splitlines():
            record = json.loads(line)
            if "train/diffusion_loss" in record:
                losses.append((int(record["step"]), float(record["train/diffusion_loss"])))
    wall = summary.get("wall_seconds")
    if wall is None:  # runs from before summary.json carried it: the checkpoint state has it
        state = folder.checkpoint(LATEST) / "train_state.json"
        wall = _json(state).get("wall_time") if state.is_file() else None
    method = config["method"]
    variant = aux_variant(config["policy"]["moe"]) if method == MOE_DP else method
    return Run(
        path=path,
        task=config["task"],
        method=method,
        variant=variant,
        policy=config["policy"],
        seed=int(config["seed"]),
        preset=config.get("preset") or "custom",
        steps=int(summary.get("step", 0)),
        wall_seconds=wall,
        evaluations=evaluations,
        losses=losses,
        skills=_skill_scores(folder.analysis_dir / "analysis.json"),
        adaptive=config.get("adaptive") or {},
        adapted=summary.get("adaptive") or {},
        precision=config.get("precision") or "fp32",
        budget=_budget(config.get("optim") or {}),
    )


def _budget(optim: dict) -> str:
    steps, epochs = optim.get("max_steps"), optim.get("num_epochs")
    if steps:
        return f"{steps // 1000}k steps" if steps % 1000 == 0 else f"{steps} steps"
    return f"{epochs} epochs" if epochs else ""


def read_control(path: Path) -> ControlResult:
    data = _json(path)
    run = path.parent.parent.parent  # RUN/control/<name>/control.json
    config = RunFolder(run).config_path
    task = _json(config)["task"] if config.is_file() else "?"
    summary = data["summary"]
    evaluation = path.parent / "eval.json"  # written beside control.json; it names the task's own order
    names = _json(evaluation).get("subtask_names") if evaluation.is_file() else None
    return ControlResult(
        path=path,
        task=task,
        controller=data["controller"],
        order=list(data["order"]),
        successes=int(summary["successes"]),
        episodes=int(summary["episodes"]),
        run=run,
        expert_choice=data.get("expert_choice", "shares"),
        demonstrated=None if names is None else list(data["order"]) == list(names),
        context=data.get("context", "real"),
        prefix_done=_prefix_done(data),
    )


def _prefix_done(control: dict) -> float | None:
    """How far episodes got through the commanded order: the mean number of its leading subtasks
    whose first completions came in that order."""
    episodes = control.get("episodes") or []
    if not episodes:
        return None
    lengths = []
    for e in episodes:
        k = 0
        for wanted, done in zip(e["commanded_order"], e["completion_order"]):
            if wanted != done:
                break
            k += 1
        lengths.append(k)
    return sum(lengths) / len(lengths)


def find(
    paths: list[str | os.PathLike], control_paths: list[str | os.PathLike] = ()
) -> tuple[list[Run], list[ControlResult]]:
    """Every run folder (a folder with config.json and an eval/ or summary.json) at or below
    the given paths, and every control.json below them and below control_paths (whose runs, e.g.
    policies trained on other demos, stay out of the other tables)."""
    runs: dict[Path, Run] = {}
    controls: dict[Path, ControlResult] = {}
    for given in [*paths, *control_paths]:
        if not Path(given).exists():
            raise ReportError(
                f"{given}: no such file or folder; expected run folders or a folder holding them"
            )
    for given in paths:
        root = Path(given)
        name = RunFolder(root).config_path.name
        configs = [root / name] if (root / name).is_file() else sorted(root.rglob(name))
        for config in configs:
            folder = RunFolder(config.parent)
            if folder.summary_path.is_file() or folder.eval_root.is_dir():
                runs.setdefault(folder.path.resolve(), read_run(folder.path))
    for given in [*paths, *control_paths]:
        for control in sorted(Path(given).rglob("control/*/control.json")):
            controls.setdefault(control.resolve(), read_control(control))
    steered = dict(runs)  # each steered run read once, as a table's run or for its nominal alone
    for control in controls.values():
        key = control.run.resolve()
        if key not in steered:
            folder = RunFolder(control.run)
            steered[key] = (
                read_run(control.run) if folder.config_path.is_file() and folder.eval_root.is_dir() else None
            )
        control.nominal = steered[key].last_success(NOMINAL) if steered[key] else None
    if not runs and not controls:
        raise ReportError(
            f"no run folders under {', '.join(map(str, paths))}: expected folders written by "
            "`moedp train` (config.json + summary.json)"
        )
    return list(runs.values()), list(controls.values())
