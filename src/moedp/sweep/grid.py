"""What a sweep is: a grid of (task, method, seed) cells and the settings every cell shares,
checked before any work starts, and where each cell's run folder lives.

    ROOT/<task>/<method>/seed<k>/        one ordinary run folder per cell (moedp.run_folder)
      eval/final/eval.json               the cell's final evaluation, what the report's tables read
    ROOT/sweeps/<name>/                  Ray Tune's experiment state; sweep.json (this spec) and
                                         results.json (every cell: done or failed, and why)

`name` is a hash of the spec, so the same command finds its own experiment again (resume), and
two sweeps over one root (e.g. the paper's Table 1, then its ablation) share the run folders of
the cells they have in common.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from moedp.errors import ConfigError
from moedp.policy.variants import ABLATIONS, VARIANTS
from moedp.training.config import config_differences

# MoE-DP with auxiliary losses switched off (the paper's Table V): sweep method -> its --set values
ABLATION_VARIANTS: dict[str, list[str]] = {name: sets for name, (_, sets, _) in ABLATIONS.items()}
FINAL_EVAL = "final"  # RUN/eval/final: the evaluation a sweep makes of each cell's last weights
SPEC_FILE, RESULTS_FILE = "sweep.json", "results.json"


class SweepError(ConfigError):
    """A sweep that cannot start or resume; the message names the option and what was expected."""


def sweep_methods() -> tuple[str, ...]:
    """What --methods takes: every variant (moedp.policy.variants), then the ablation's names."""
    return (*VARIANTS, *ABLATIONS)


def base_method(method: str) -> str:
    """The `moedp train --policy` of a sweep method (an ablation variant trains moe_dp)."""
    return ABLATIONS[method][0] if method in ABLATIONS else method


def method_overrides(method: str) -> list[str]:
    return list(ABLATION_VARIANTS.get(method, []))


def cell_dir(root: str | Path, task: str, method: str, seed: int) -> Path:
    """The run folder of one cell."""
    return Path(root) / task / method / f"seed{seed}"


def final_eval_dir(run: str | Path) -> Path:
    from moedp.run_folder import RunFolder

    return RunFolder(run).eval_root / FINAL_EVAL


def dataset_path(data: str | Path, task: str, observations: str = "lowdim") -> Path:
    """<data>/<task>.hdf5; demos with camera frames (observations "image"): <data>/<task>_image.hdf5."""
    return Path(data) / (f"{task}.hdf5" if observations == "lowdim" else f"{task}_{observations}.hdf5")


def observations_of(cameras) -> str:
    """The demos a policy with these cameras trains on: "image" (frames stored) or "lowdim"."""
    return "image" if cameras else "lowdim"


@dataclass
class SweepSpec:
    tasks: list[str]
    methods: list[str]
    seeds: list[int]
    root: str  # absolute: trials run in Tune's own working folders, on any node of a cluster
    data: str  # absolute; dataset_path(data, task, ...), collected before the trials start when missing
    demos: int = 100
    preset: str = "cpu_lowdim"
    sets: list[str] = field(default_factory=list)  # --set for every cell's `moedp train`
    max_train_steps: int | None = None
    episodes: int = 50
    conditions: str = "both"
    max_episode_steps: int | None = None
    cpus_per_trial: int = 1  # also the cell's torch threads and evaluation env workers
    analyze: bool = False  # `moedp analyze` each MoE run (the report's skill columns, control's skill map)

    @property
    def name(self) -> str:
        """The experiment's folder name: the same for the same spec, whatever the root's path."""
        identity = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("root", "data")}
        digest = hashlib.sha1(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:10]
        return f"sweep-{digest}"

    @property
    def experiment_dir(self) -> Path:
        return Path(self.root) / "sweeps" / self.name

    def cells(self) -> list[tuple[str, str, int]]:
        return [(t, m, s) for t in self.tasks for m in self.methods for s in self.seeds]

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1) + "\n"

    @classmethod
    def read(cls, path: str | Path) -> SweepSpec:
        return cls(**json.loads(Path(path).read_text()))

    def train_overrides(self, method: str) -> list[str]:
        return [*method_overrides(method), *self.sets]

    def train_config(self, task: str, method: str, seed: int) -> dict:
        """The config.json `moedp train` would write for a cell on this machine, sizes read from the
        data left at -1: precision `auto` is written as what it chooses here (the trainer records the
        arithmetic a run used)."""
        from moedp.policy.precision import default_device, resolve_precision
        from moedp.training.resolve import resolve_config

        config = resolve_config(
            self.preset, task, base_method(method), self.train_overrides(method), seed=seed
        )
        config.precision = resolve_precision(config.precision, default_device())[0]
        return json.loads(config.to_json())

    def check_existing_runs(self) -> None:
        """A cell whose run folder exists must have been trained as this sweep would train it:
        otherwise the sweep would report another experiment's run as its own."""
        from moedp.run_folder import RunFolder, RunFolderError

        for task, method, seed in self.cells():
            folder = RunFolder(cell_dir(self.root, task, method, seed))
            if not folder.config_path.is_file():
                continue
            # read back as moedp train reads it: a config.json from before a field existed has its default
            try:
                found = json.loads(folder.config().to_json())
            except RunFolderError as err:
                raise SweepError(f"--root {self.root}: {err}") from None
            wanted = self.train_config(task, method, seed)
            changed = [
                f"{k}: {a!r} here, {b!r} in the sweep"
                for k, a, b in config_differences(found, wanted)
                if k != "data.dataset" and b != INFER
            ]
            if changed:
                raise SweepError(
                    f"--root {self.root}: {folder.path} was trained otherwise ({'; '.join(changed[:3])}); "
                    "give another --root, or the options that run was trained with"
                )

    def check(self) -> None:
        """Every option's value, before Ray starts: tasks, methods, seeds, and the --set values
        against each method's config (the same check `moedp train` makes)."""
        from moedp import sim
        from moedp.training.presets import PRESETS
        from moedp.training.resolve import resolve_config

        for option, values in (("--tasks", self.tasks), ("--methods", self.methods), ("--seeds", self.seeds)):
            if not values:
                raise SweepError(f"{option}: expected at least one value")
            if len(set(values)) != len(values):
                raise SweepError(f"{option}: {' '.join(map(str, values))} names a value twice")
        known = sim.task_names()
        for task in self.tasks:
            if task not in known:
                raise SweepError(f"--tasks {task}: unknown task; expected one of {', '.join(known)}")
        for method in self.methods:
            if method not in sweep_methods():
                raise SweepError(f"--methods {method}: expected one of {', '.join(sweep_methods())}")
        if self.preset not in PRESETS:
            raise SweepError(f"--preset {self.preset}: expected one of {', '.join(sorted(PRESETS))}")
        for task in self.tasks:
            for method in self.methods:
                try:
                    resolve_config(self.preset, task, base_method(method), self.train_overrides(method))
                except ConfigError as err:
                    raise SweepError(f"{err} (task {task}, method {method})") from None
        self.check_existing_runs()


INFER = -1  # moedp.training.config.INFER_FROM_DATA: a size `moedp train` reads from the data
