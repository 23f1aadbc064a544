"""`moedp sweep --auto-moe`: choose a task's MoE settings (experts, top-k, lambda, beta) by Ray
Tune's ASHA on the validation loss, and write them as a file `moedp train --set-file` takes.

Each trial is an ordinary MoE-DP run folder, ROOT/auto_moe/<task>/<trial id>/, trained in rungs
of `rung_steps` optimiser steps (`moedp train`, then `moedp train --resume --max-train-steps`);
after each rung it reports the run's latest `valid/loss` (logged at every epoch end, so a rung
must span an epoch), and ASHA stops the trials that trail at that rung. The winner's settings go
to ROOT/auto_moe/<task>/best.set:

    # valid/loss 0.1234 after 4000 steps: ROOT/auto_moe/table_cleanup/<trial id>
    policy.moe.num_experts=8
    ...
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from moedp.sweep.grid import SweepError, dataset_path

# the search space: what the paper's Table 2 varies per task, around its values
EXPERTS, TOP_K = (4, 8, 16), (1, 2, 4)
LAMBDA, BETA = (0.01, 0.3), (0.001, 0.1)  # log-uniform ranges: load balancing, entropy weights
KEYS = {"num_experts": "policy.moe.num_experts", "top_k": "policy.moe.top_k",
        "load_balance_weight": "policy.moe.load_balance_weight", "entropy_weight": "policy.moe.entropy_weight"}
BEST_FILE = "best.set"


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
        return Path(self.root) / "auto_moe" / self.task

    @property
    def experiment_dir(self) -> Path:
        return Path(self.root) / "sweeps" / self.name

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1) + "\n"

    def check(self) -> None:
        from moedp import sim
        from moedp.training.config import TrainConfig, apply_overrides
        from moedp.training.presets import PRESETS, make_preset

        if self.task not in sim.task_names():
            raise SweepError(f"--tasks {self.task}: unknown task; expected one of {', '.join(sim.task_names())}")
        if self.preset not in PRESETS:
            raise SweepError(f"--preset {self.preset}: expected one of {', '.join(sorted(PRESETS))}")
        searched = [s for s in self.sets if s.partition("=")[0] in KEYS.values()]
        if searched:
            raise SweepError(f"--set {searched[0]}: --auto-moe searches {', '.join(KEYS.values())}; leave them out")
        try:
            TrainConfig.from_dict(apply_overrides(make_preset(self.preset, self.task, "moe_dp").to_dict(), self.sets))
        except (TypeError, ValueError) as err:
            raise SweepError(str(err)) from None


def search_space():
    from ray import tune

    return {"num_experts": tune.choice(EXPERTS), "top_k": tune.choice(TOP_K),
            "load_balance_weight": tune.loguniform(*LAMBDA), "entropy_weight": tune.loguniform(*BETA)}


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
    from moedp.sweep.cell import CellError, moedp

    sets = [a for s in [*spec.sets, *overrides(choice)] for a in ("--set", s)]
    for rung in range(1, spec.rungs + 1):
        until = ["--max-train-steps", str(rung * spec.rung_steps)]
        if RunFolder(run).config_path.is_file():
            moedp(["train", "--resume", str(run), "--seed", str(spec.seed), *sets, *until])
        else:
            moedp(["train", "--task", spec.task, "--dataset", str(dataset_path(spec.data, spec.task)), "--policy", "moe_dp",
                   "--preset", spec.preset, "--seed", str(spec.seed), "--out", str(run), *sets, *until])
        latest = latest_valid_loss(run)
        if latest is None:
            raise CellError(f"{run}: no valid/loss after {rung * spec.rung_steps} steps: the data needs validation demos "
                            "(mask/valid, or --set data.valid_fraction=0.1) and a rung as long as an epoch (--rung-steps)")
        progress = json.loads(RunFolder(run).summary_path.read_text())
        report(*latest)
        if progress["step"] >= progress["total_steps"]:
            return


def write_best(spec: AutoMoeSpec, choice: dict, run: str, step: int, loss: float) -> Path:
    from moedp.atomic import atomic_path

    path = spec.folder / BEST_FILE
    lines = [f"# valid/loss {loss:.6g} after {step} steps: {run}", *overrides(choice)]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return path
