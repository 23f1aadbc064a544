"""The checks every command makes before anything loads (no torch, no robosuite, no dataset):
the run folder and its weights, the checkpoint, the conditions against the run's task, the
output folder. Each failure is a `UsageError` (exit 2) naming the option and what was expected,
answered well under a second; the libraries check the same things again, later and slower.
"""

from __future__ import annotations

import contextlib
import difflib
import io
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from moedp.commands import CommandError, UsageError
from moedp.commands.task_index import task_facts, task_names


def did_you_mean(word: str, candidates: Iterable[str], cutoff: float = 0.6) -> str:
    """'; did you mean X?' (or 'X or Y') for the candidates close to `word`, else ''."""
    close = difflib.get_close_matches(str(word), [str(c) for c in candidates], n=2, cutoff=cutoff)
    return f"; did you mean {' or '.join(close)}?" if close else ""


def check_task(name: str, option: str = "--task") -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(subtasks, disturbance objects) of a registered task; an unknown name is a UsageError."""
    try:
        return task_facts(name)
    except ValueError:
        raise UsageError(
            f"{option + ' ' if option else ''}{name}: no such task{did_you_mean(name, task_names())} "
            f"(moedp tasks lists them: {', '.join(task_names())})"
        ) from None


def check_conditions(task: str, conditions: str, option: str = "--condition") -> list[str]:
    """The concrete conditions `conditions` means for `task`; a term the grammar or the task
    lacks is a UsageError (e.g. `disturbed:banana` for a task without a banana)."""
    from moedp.evaluation.conditions import ConditionError, expand_conditions

    _, objects = check_task(task, f"{option}: the run's task")
    try:
        return expand_conditions(conditions, objects, f"task {task!r}")
    except ConditionError as err:
        raise UsageError(f"{option}: {err}") from None


@dataclass(frozen=True)
class CheckedRun:
    """A run whose config reads and whose chosen checkpoint holds weights; nothing loaded."""

    run: object  # moedp.run_folder.RunFolder
    config: dict
    task: str | None
    checkpoint: str  # the checkpoint's name (best, latest) or the path given
    policy_dir: Path
    note: str  # "no best checkpoint ...; using latest", to print once the other checks pass too

    def say_note(self) -> None:
        if self.note:
            print(self.note)


def check_run(
    run: str | os.PathLike, checkpoint: str | None = None, option: str = "--run", need_task: bool = True
) -> CheckedRun:
    """Open `run` (a folder or a Hub repo id), read its config and find the weights that
    --checkpoint names, by moedp.run_folder's rule; every problem is a UsageError naming `option`."""
    from moedp.run_folder import RunFolderError, open_run

    local = Path(run)
    if _looks_local(run) and not local.exists():
        raise UsageError(
            f"{option} {run}: no such folder; expected a run folder written by `moedp train`"
            f"{_nearby_runs(local)}"
        )
    if local.is_file():
        raise UsageError(f"{option} {run}: a file, not a run folder written by `moedp train`")
    try:
        folder = open_run(run)
        config = folder.read_config()
    except RunFolderError as err:
        raise UsageError(str(err)) from None
    if not isinstance(config, dict):
        raise UsageError(
            f"{folder.config_path}: expected a JSON object (a run's config), got {type(config).__name__}"
        )
    task = config.get("task")
    if need_task and not task:
        raise UsageError(
            f"{folder.config_path}: no 'task' key; this run was trained on a dataset without a "
            "simulation task, so there is nothing to roll out"
        )
    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(said):  # the fallback note waits until every check passed
            name, policy_dir = folder.resolve_checkpoint(checkpoint)
    except RunFolderError as err:
        raise UsageError(str(err)) from None
    missing = [f for f in ("config.json", "model.safetensors") if not (policy_dir / f).is_file()]
    if missing:
        raise UsageError(
            f"--checkpoint {name}: {policy_dir} lacks {' and '.join(missing)}; the run has no weights "
            "there (runs exported without weights cannot be evaluated)"
        )
    return CheckedRun(folder, config, task, name, policy_dir, said.getvalue().strip())


def check_policy_path(path: str | os.PathLike, option: str = "--checkpoint") -> tuple[Path, str | None]:
    """(policy folder, task or None) for a --checkpoint that stands alone (no --run): a policy
    folder, a training checkpoint, a run folder, or a Hub repo id of one."""
    from moedp.run_folder import CHECKPOINT_NAMES, RunFolder, RunFolderError, resolve_policy_path

    if str(path) in CHECKPOINT_NAMES:
        raise UsageError(
            f"{option} {path}: names a checkpoint of --run, and this command has no --run; give the "
            f"run folder (its best, else latest), RUN/checkpoints/{path} or a policy folder"
        )
    if _looks_local(path) and not Path(path).exists():
        raise UsageError(
            f"{option} {path}: no such file or folder; expected a run folder, a training checkpoint "
            "or a policy folder"
        )
    try:
        _, policy_dir = resolve_policy_path(path)
    except RunFolderError as err:  # the run folder's message names --run; here it is --checkpoint
        raise UsageError(re.sub(r"^--run ", f"{option} ", str(err))) from None
    task = None
    for folder in (policy_dir, *policy_dir.parents[:3]):  # RUN/checkpoints/<name>/policy -> RUN
        if RunFolder(folder).is_run():
            try:
                task = RunFolder(folder).read_config().get("task")
            except (RunFolderError, AttributeError):
                task = None
            break
    return policy_dir, task


def check_out(path: str | os.PathLike, overwrite: bool, option: str = "--out", alternative: str = "") -> None:
    """Earlier output is replaced only with --overwrite (moedp.atomic.refuse_existing's wording); an
    output that cannot be written is refused."""
    from moedp.atomic import refuse_existing, unwritable_reason

    refuse_existing(path, overwrite, UsageError, alternative)
    reason = unwritable_reason(path)
    if reason is not None:  # the machine's state, not the options: a failure (exit 1), as in `moedp train`
        raise CommandError(f"{option} {path}: cannot be written: {reason}")


def chunk_shape(run_config: dict):
    """(horizon, n_obs_steps, n_action_steps) of a run's policy as attributes, read from its
    config.json without loading anything (PolicyConfig's defaults where the file has none)."""
    from types import SimpleNamespace

    from moedp.policy.config import PolicyConfig

    section, defaults = run_config.get("policy") or {}, PolicyConfig()
    return SimpleNamespace(
        **{
            key: section.get(key, getattr(defaults, key))
            for key in ("horizon", "n_obs_steps", "n_action_steps")
        }
    )


DEVICE = re.compile(r"(cpu|cuda|cuda:\d+|mps|meta|xpu(:\d+)?)")


def check_device_spelling(name: str | None, option: str = "--device") -> None:
    """A --device that torch could never parse is refused before torch is imported."""
    if name is not None and not DEVICE.fullmatch(name):
        raise UsageError(
            f"{option} {name}: not a torch device; expected cpu, cuda, cuda:N or mps"
            f"{did_you_mean(name, ('cpu', 'cuda', 'mps'))}"
        )


def device_problem(name: str) -> str | None:
    """Why torch cannot run on `name` here (imports torch, not a policy), or None."""
    import torch

    device = torch.device(name)
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            return f"--device {name}: no CUDA GPU is available here; use --device cpu"
        if device.index is not None and device.index >= count:
            return f"--device {name}: this machine has {count} CUDA GPU(s) (cuda:0 to cuda:{count - 1})"
    elif device.type == "mps" and not torch.backends.mps.is_available():
        return f"--device {name}: MPS (Apple GPU) is not available here; use --device cpu"
    return None


def _looks_local(value: str | os.PathLike) -> bool:
    from moedp import hub

    return hub.is_local(value)


def _nearby_runs(path: Path) -> str:
    """'; did you mean runs/X?' for run folders beside `path` with a close name."""
    try:
        beside = [p for p in path.parent.iterdir() if (p / "config.json").is_file()]
    except OSError:
        return ""
    close = difflib.get_close_matches(path.name, [p.name for p in beside], n=2)
    return f"; did you mean {' or '.join(str(path.parent / name) for name in close)}?" if close else ""
