"""`moedp sweep --auto-moe`: choose a task's MoE settings (experts, top-k, lambda, beta) by Ray
Tune's ASHA on the validation loss, and write them as a file `moedp train --set-file` takes.

Each trial is an ordinary MoE-DP run folder, ROOT/auto_moe/<task>/<trial id>/, trained in rungs
of `rung_steps` optimiser steps (moedp.training.train, then resumed with a larger `until_step`);
after each rung it reports the run's latest `valid/loss` (logged at every epoch end, so a rung
must span an epoch), and ASHA stops the trials that trail at that rung. The winner's settings go
to ROOT/auto_moe/<task>/best.set:

    # valid/loss 0.1234 after 4000 steps: ROOT/auto_moe/table_cleanup/<trial id>
    policy.moe.num_experts=8
    ...

With `Scoring.top` K > 0 (`--score-top`) the validation loss only shortlists: the K configurations
with the lowest loss among those trained longest are scored in closed loop (an evaluation of their
latest weights into RUN/eval/auto_moe, and their analysis for the skill purity on the demos), and
the one with the highest mean success over the evaluated conditions wins (lower loss breaks a tie).
A low denoising loss does not make a policy that finishes its subtasks.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from moedp.policy.variants import MOE_DP
from moedp.sweep.grid import SweepError

# the search space: what the paper's Table 2 varies per task, around its values
EXPERTS, TOP_K = (4, 8, 16), (1, 2, 4)
LAMBDA, BETA = (0.01, 0.3), (0.001, 0.1)  # log-uniform ranges: load balancing, entropy weights
KEYS = {
    "num_experts": "policy.moe.num_experts",
    "top_k": "policy.moe.top_k",
    "load_balance_weight": "policy.moe.load_balance_weight",
    "entropy_weight": "policy.moe.entropy_weight",
}
BEST_FILE = "best.set"
SEARCH_FOLDER = "auto_moe"  # ROOT/<this>/<task>/<trial id>: a search's trials; best.set beside them
SCORE_EVAL = "auto_moe"  # RUN/eval/<this>: a scored configuration's closed-loop evaluation


def is_trial(run: Path) -> bool:
    """Whether a run folder is one of a search's trials (the layout `AutoMoeSpec.folder` writes)."""
    return run.parent.parent.name == SEARCH_FOLDER


@dataclass
class AutoMoeSpec:
    task: str
    seed: int
    root: str
    data: str
    samples: int = 16  # configurations tried
    rung_steps: int = 1000  # optimiser steps between two ASHA decisions
    rungs: int = 4  # a trial that is never stopped trains rungs x rung_steps steps
    demos: int = 100
    preset: str = "cpu_lowdim"
    sets: list[str] = field(default_factory=list)
    cpus_per_trial: int = 1

    @property
    def name(self) -> str:
        identity = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("root", "data")}
        return "auto-moe-" + hashlib.sha1(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:10]

    @property
    def folder(self) -> Path:
        return Path(self.root) / SEARCH_FOLDER / self.task

    @property
    def experiment_dir(self) -> Path:
        return Path(self.root) / "sweeps" / self.name

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1) + "\n"

    def check(self) -> None:
        from moedp import sim
        from moedp.errors import ConfigError
        from moedp.training.presets import PRESETS
        from moedp.training.resolve import resolve_config

        if self.task not in sim.task_names():
            raise SweepError(
                f"--tasks {self.task}: unknown task; expected one of {', '.join(sim.task_names())}"
            )
        if self.preset not in PRESETS:
            raise SweepError(f"--preset {self.preset}: expected one of {', '.join(sorted(PRESETS))}")
        searched = [s for s in self.sets if s.partition("=")[0] in KEYS.values()]
        if searched:
            raise SweepError(
                f"--set {searched[0]}: --auto-moe searches {', '.join(KEYS.values())}; leave them out"
            )
        try:
            resolve_config(self.preset, self.task, MOE_DP, self.sets)
        except ConfigError as err:
            raise SweepError(str(err)) from None


def search_space():
    from ray import tune

    return {
        "num_experts": tune.choice(EXPERTS),
        "top_k": tune.choice(TOP_K),
        "load_balance_weight": tune.loguniform(*LAMBDA),
        "entropy_weight": tune.loguniform(*BETA),
    }


def overrides(choice: dict) -> list[str]:
    """A trial's configuration as `--set` values."""
    return [f"{key}={choice[name]}" for name, key in KEYS.items()]


def latest_valid_loss(run: Path) -> tuple[int, float] | None:
    from moedp.run_folder import RunFolder

    found = None
    metrics = RunFolder(run).metrics_path
    for line in metrics.read_text().splitlines() if metrics.is_file() else []:
        record = json.loads(line)
        if "valid/loss" in record:
            found = (int(record["step"]), float(record["valid/loss"]))
    return found


def run_trial(spec: AutoMoeSpec, choice: dict, run: Path, report) -> None:
    """Train one configuration rung by rung, calling report(step, valid_loss) after each; ASHA
    ends the trial between two reports when it trails."""
    from moedp.run_folder import RunFolder
    from moedp.sweep.cell import CellError, train_run

    for rung in range(1, spec.rungs + 1):
        train_run(
            run,
            spec.preset,
            spec.task,
            MOE_DP,
            spec.seed,
            [*spec.sets, *overrides(choice)],
            spec.data,
            rung * spec.rung_steps,
        )
        latest = latest_valid_loss(run)
        if latest is None:
            raise CellError(
                f"{run}: no valid/loss after {rung * spec.rung_steps} steps: the data needs validation demos "
                "(mask/valid, or --set data.valid_fraction=0.1) and a rung as long as an epoch (--rung-steps)"
            )
        progress = json.loads(RunFolder(run).summary_path.read_text())
        report(*latest)
        if progress["step"] >= progress["total_steps"]:
            return


@dataclass(frozen=True)
class Scoring:
    """How the shortlist is scored in closed loop (not part of the search's identity: the same
    search can be scored again with other settings)."""

    top: int = 0  # configurations scored (0: choose by valid/loss alone)
    episodes: int = 20
    conditions: str = "both"
    max_episode_steps: int | None = None
    workers: int = 1


def shortlist(rows: list[dict], top: int | None = None) -> list[dict]:
    """The rows ASHA let train longest, lowest valid/loss first (a loss after fewer steps is no
    fair rival); the first `top` of them."""
    reported = [r for r in rows if r["status"] != "failed" and r.get("valid_loss") is not None]
    if not reported:
        return []
    longest = max(r["rungs"] for r in reported)
    ranked = sorted((r for r in reported if r["rungs"] == longest), key=lambda r: r["valid_loss"])
    return ranked[:top] if top else ranked


def score(row: dict, scoring: Scoring) -> dict:
    """Closed-loop success per condition and skill purity of one searched run; each stage is
    skipped when its output exists (a rerun scores nothing twice)."""
    from moedp.run_folder import LATEST, RunFolder
    from moedp.sweep.cell import analyze_run, evaluate_latest

    run = RunFolder(row["run"])
    out = run.path / "eval" / SCORE_EVAL
    if not (out / "eval.json").is_file():
        evaluate_latest(
            run.path,
            out,
            scoring.episodes,
            scoring.conditions,
            workers=scoring.workers,
            threads=1,
            max_episode_steps=scoring.max_episode_steps,
        )
    analysis = run.analysis_dir / "analysis.json"
    if not analysis.is_file():
        analyze_run(run.path, checkpoint=LATEST, eval_dir=out, timelines=1)
    summary = json.loads((out / "eval.json").read_text())["summary"]
    success = {condition: float(s["success_rate"]) for condition, s in summary.items()}
    return {
        "success": success,
        "mean_success": sum(success.values()) / len(success),
        "purity": float(json.loads(analysis.read_text())["demos"]["purity"]),
    }


def choose(rows: list[dict], scoring: Scoring) -> dict | None:
    """The winning row: by closed-loop success among the scored shortlist, else by valid/loss."""
    candidates = shortlist(rows, scoring.top)
    if not candidates:
        return None
    if not scoring.top:
        return candidates[0]
    for row in candidates:
        row.update(score(row, scoring))
    return max(candidates, key=lambda r: (r["mean_success"], -r["valid_loss"]))


def write_best(spec: AutoMoeSpec, row: dict) -> Path:
    from moedp.atomic import atomic_path

    path = spec.folder / BEST_FILE
    said = [f"# valid/loss {row['valid_loss']:.6g} after {row['step']} steps: {row['run']}"]
    if "success" in row:
        rates = ", ".join(f"{c} {v:.0%}" for c, v in row["success"].items())
        said.append(f"# closed loop: {rates}; skill purity {row['purity']:.2f}")
    lines = [*said, *overrides(row["config"])]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return path
