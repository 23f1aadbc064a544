"""A run folder: what `moedp train` writes, where every other command reads and writes in it,
and the one rule for choosing its checkpoint.

    RUN/
      config.json                       the TrainConfig (moedp train)
      summary.json, metrics.jsonl, tb/  training progress
      checkpoints/<name>/               training checkpoints: `latest` (always), `best` (only when
        policy/                         the run evaluates while training); policy/ holds the EMA
                                        weights every command loads
      eval/epoch_NNNN/                  evaluations during training
      eval/<checkpoint>-<conditions>/   moedp eval: eval.json, routing.npz, videos/
      analysis/                         moedp analyze: analysis.json, figures, overlay videos
      skill_map.json                    moedp analyze; read by moedp control and moedp serve
      control/<controller>-<order>/     moedp control: control.json and its eval files
      vlm_knowledge.json                the vlm controller's stage-1 knowledge base (cached)

Read back typed: `RunFolder.config()` is the run's TrainConfig, `RunFolder.training_data()` the
demos it trained on (dataset file, key map, training and validation split) as the trainer chose them.

The policy of an MoE-DP run, for analysis and control: `moedp.run_folder.loader.load_run_policy`.

Checkpoint rule (`resolve_checkpoint`): no choice means `best` when the run has one, else
`latest`, said once on stdout; a name (`best`, `latest`) means that one; anything else is a path
to a policy folder (config.json + model.safetensors) or to another run folder.

A run from the Hugging Face Hub (`--run org/name[@revision]`, `open_run`) is read in the Hugging
Face cache (moedp.hub) and never written there: `RunFolder.out`, where the commands write, is
runs/hub/<org>/<name>; for a local run it is the run itself.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from moedp import hub
from moedp.errors import RunFolderError  # defined there: a run folder, checkpoint or file that cannot be used

if TYPE_CHECKING:  # imported where used: reading a run's paths needs none of the config's modules
    from moedp.training.config import TrainConfig

CONFIG_FILE = "config.json"
SUMMARY_FILE = "summary.json"  # training progress, rewritten at each checkpoint
SKILL_MAP_FILE = "skill_map.json"  # the format: moedp.skills.skill_map
CONTROL_FILE = "control.json"  # RUN/control/<name>/: what moedp control found (moedp.control.rollout)
BEST, LATEST = (
    "best",
    "latest",
)  # RUN/checkpoints/<name>: the best evaluated one (if the run evaluates), the last
CHECKPOINT_NAMES = (BEST, LATEST)  # the default order: the first that exists is used
POLICY_FILES = ("config.json", "model.safetensors")  # a policy folder (moedp.policy.checkpoint)
POLICY_DIR = "policy"  # RUN/checkpoints/<name>/policy: the EMA weights every command loads
CHECKPOINT_HELP = (
    "best, latest, or a policy folder's path or Hub repo id (default: best if the run has one, else latest)"
)


@dataclass(frozen=True)
class TrainingData:
    """The demonstrations a run trained on (RunFolder.training_data): the hdf5 file, the key map
    from the policy's observation names to the file's, and the training and validation demos."""

    dataset: Path
    key_map: dict[str, str]
    train: list[str]
    valid: list[str]

    @property
    def demos(self) -> list[str]:
        """Training and validation demos together, in the file's order."""
        from moedp.data.hdf5 import demo_sort_key

        return sorted([*self.train, *self.valid], key=demo_sort_key)


@dataclass(frozen=True)
class RunFolder:
    """Paths under a run folder; nothing is read or created until asked. `path` is where the run
    is read, `out` where commands write into it (the same folder, except for a run in the Hugging
    Face cache: see the module docstring)."""

    path: Path
    out: Path

    def __init__(self, path: str | os.PathLike):
        object.__setattr__(self, "path", Path(path))
        object.__setattr__(self, "out", hub.outputs_for(path) or Path(path))

    # --- written by moedp train -----------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        return self.path / CONFIG_FILE

    @property
    def summary_path(self) -> Path:
        return self.path / SUMMARY_FILE

    @property
    def metrics_path(self) -> Path:
        return self.path / "metrics.jsonl"

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    def checkpoint(self, name: str) -> Path:
        """RUN/checkpoints/<name>: the training checkpoint (policy, optimiser, train state)."""
        return self.checkpoints / name

    def policy_dir(self, name: str) -> Path | None:
        """RUN/checkpoints/<name>/policy, or <name>.old's when a kill came between the two renames
        that publish a checkpoint; None when neither exists."""
        for candidate in (name, f"{name}.old"):
            path = self.checkpoints / candidate / POLICY_DIR
            if path.is_dir():
                return path
        return None

    def epoch_eval_dir(self, epoch: int) -> Path:
        return self.path / "eval" / f"epoch_{epoch:04d}"

    # --- written by the other commands ----------------------------------------------------------
    @property
    def eval_root(self) -> Path:
        return self.out / "eval"

    def eval_dir(self, checkpoint: str, conditions: str, n_action_steps: int | None = None) -> Path:
        """moedp eval's default output: RUN/eval/<checkpoint>-<conditions>; executing another
        n_action_steps than the run trained with, RUN/inference/ta<N>-<checkpoint>-<conditions>
        (outside eval/, so that the report does not count it as the run's success)."""
        name = f"{Path(checkpoint).name}-{conditions.replace(':', '_').replace(',', '+')}"
        if n_action_steps is None:
            return self.eval_root / name
        return self.out / "inference" / f"ta{n_action_steps}-{name}"

    @property
    def analysis_dir(self) -> Path:
        return self.out / "analysis"

    @property
    def skill_map_path(self) -> Path:
        """The run's skill map: the one written for it (moedp analyze), else the one it came with,
        else its analysis folder's copy (all a run exported by `moedp export` keeps); the first
        when none exists."""
        candidates = [self.out, self.path, self.analysis_dir, self.path / "analysis"]
        paths = [folder / SKILL_MAP_FILE for folder in candidates]
        return next((p for p in paths if p.is_file()), paths[0])

    @property
    def skill_map_out_path(self) -> Path:
        """Where moedp analyze writes the skill map."""
        return self.out / SKILL_MAP_FILE

    @property
    def control_root(self) -> Path:
        return self.out / "control"

    def control_dir(self, name: str) -> Path:
        return self.control_root / name

    @property
    def vlm_knowledge_path(self) -> Path:
        return self.out / "vlm_knowledge.json"

    # --- reading --------------------------------------------------------------------------------
    def is_run(self) -> bool:
        return self.config_path.is_file() and self.checkpoints.is_dir()

    def read_config(self) -> dict:
        """config.json as a dict; a missing or malformed file is a one-line RunFolderError."""
        if not self.config_path.is_file():
            raise RunFolderError(
                f"--run {self.path}: no {CONFIG_FILE}; expected a run folder written by `moedp train`"
            )
        try:
            return json.loads(self.config_path.read_text())
        except json.JSONDecodeError as err:
            raise RunFolderError(f"{self.config_path}: not valid JSON ({err})") from None
        except RecursionError:
            raise RunFolderError(f"{self.config_path}: JSON nested too deeply to be a run config") from None

    def config(self) -> TrainConfig:
        """config.json as the TrainConfig the run trained with; a missing, malformed or invalid
        file is a one-line RunFolderError."""
        from moedp.training.config import TrainConfig

        values = self.read_config()
        try:
            return TrainConfig.from_dict(values)
        except (TypeError, ValueError) as err:
            raise RunFolderError(f"{self.config_path}: {err}") from None

    def training_data(self) -> TrainingData:
        """The demos the run trained on, resolved as its trainer resolved them: config.json's
        data.dataset (the trainer stores the path it read, after a LeRobot import the hdf5 in the
        run folder) and its split of that file (TrainConfig.split_demos). Only the data section
        and the seed are read, so a config.json written by hand with just those works too."""
        from moedp.training.config import TrainConfig

        values = self.read_config()
        try:  # the rest of the config at its defaults: the split depends on data and seed alone
            config = TrainConfig.from_dict({key: values[key] for key in ("data", "seed") if key in values})
        except (TypeError, ValueError) as err:
            raise RunFolderError(f"{self.config_path}: {err}") from None
        if not config.data.dataset:
            raise RunFolderError(
                f"{self.config_path}: no data.dataset; cannot tell which demos the run trained on"
            )
        path = Path(config.data.dataset)
        beside = self.path / path.name  # a LeRobot import lives in the run folder: follow a moved run
        if not path.is_file() and beside.is_file() and path.parent.name == self.path.name:
            path = beside
        if not path.is_file():
            raise RunFolderError(
                f"{self.config_path}: data.dataset {path} does not exist "
                f"(moved? runs from before absolute paths stored it relative to where train ran)"
            )
        train, valid = config.split_demos(path)
        return TrainingData(path, dict(config.data.key_map or {}), train, valid)

    def resolve_checkpoint(self, checkpoint: str | os.PathLike | None = None) -> tuple[str, Path]:
        """(name, policy folder) by the module's checkpoint rule."""
        if checkpoint is not None and str(checkpoint) not in CHECKPOINT_NAMES:
            return resolve_policy_path(checkpoint)
        for name in [str(checkpoint)] if checkpoint else CHECKPOINT_NAMES:
            path = self.policy_dir(name)
            if path is not None:
                if checkpoint is None and name != CHECKPOINT_NAMES[0]:
                    print(
                        f"{self.path}: no {CHECKPOINT_NAMES[0]} checkpoint (no evaluation during training); "
                        f"using {name}"
                    )
                return name, path
        found = sorted(p.name for p in self.checkpoints.glob("*") if (p / POLICY_DIR).is_dir())
        wanted = checkpoint or " or ".join(CHECKPOINT_NAMES)
        raise RunFolderError(
            f"--run {self.path}: no checkpoints/{wanted}/policy; checkpoints in this run: "
            f"{', '.join(found) or 'none'}"
        )


def locate(path: str | os.PathLike, option: str = "--run") -> Path:
    """A local path as given; a Hub repo id (org/name[@revision]) -> its snapshot folder in the
    Hugging Face cache (downloaded unless HF_HUB_OFFLINE=1); a RunFolderError names `option`."""
    try:
        return hub.resolve_run(path, what=option)
    except hub.HubError as err:
        raise RunFolderError(str(err)) from None


def open_run(run: str | os.PathLike) -> RunFolder:
    """The run to read for --run: a local folder, or a run pushed to the Hub by moedp.hub.push_run."""
    folder = RunFolder(locate(run))
    if folder.path != Path(run) and not folder.is_run():
        kind = "a policy folder (DiffusionPolicy.push_to_hub)" if is_policy_folder(folder.path) else "no run"
        raise RunFolderError(
            f"--run {run}: the Hub repo holds {kind}, not a run pushed by moedp.hub.push_run "
            f"(config.json + checkpoints/); give a policy as --checkpoint {run}"
        )
    return folder


def is_policy_folder(path: str | os.PathLike) -> bool:
    return all((Path(path) / name).is_file() for name in POLICY_FILES)


def resolve_policy_path(path: str | os.PathLike) -> tuple[str, Path]:
    """(name, policy folder) for a path given as --checkpoint: a policy folder, a training
    checkpoint (its policy/), or a run folder (the checkpoint rule inside it); each may be a Hub repo id."""
    path = locate(path, "--checkpoint")
    if is_policy_folder(path):
        return str(path), path
    if is_policy_folder(path / POLICY_DIR):
        return str(path), path / POLICY_DIR
    if RunFolder(path).is_run():
        return RunFolder(path).resolve_checkpoint()
    raise RunFolderError(
        f"--checkpoint {path}: expected {', '.join(CHECKPOINT_NAMES)}, a policy folder "
        f"({' + '.join(POLICY_FILES)}) or a run folder written by `moedp train`"
    )


def resolve_checkpoint(
    run: str | os.PathLike, checkpoint: str | os.PathLike | None = None
) -> tuple[str, Path]:
    """(name, policy folder) of `run` by the checkpoint rule (see the module docstring)."""
    return RunFolder(run).resolve_checkpoint(checkpoint)


def read_run_config(run: str | os.PathLike) -> dict:
    return RunFolder(run).read_config()


def is_moe_run(run_config: dict) -> bool:
    """A run with a router (expert analysis and control apply): its method's layer is routed and
    its config has it (a config from before methods were recorded is MoE-DP's)."""
    from moedp.policy.variants import MOE_DP, VARIANTS

    variant = VARIANTS.get(run_config.get("method", MOE_DP))
    return (variant is None or variant.routed) and (run_config.get("policy") or {}).get("moe") is not None
