"""Training checkpoints: everything needed to continue a run exactly, without pickle.

    checkpoints/<name>/
      policy/                  EMA weights as a DiffusionPolicy checkpoint (what evaluation loads)
      model.safetensors        the trained (non-EMA) weights
      optimizer.safetensors    optimiser tensors (AdamW moments, step counts)
      train_state.json         step, epoch, position in the epoch, EMA step, optimiser scalars, history

Publication, and what a kill can cost. A checkpoint is written into `.<name>.<pid>.tmp` beside
its place; its files are fsynced before `train_state.json` (the completion marker) is written
and fsynced, so a folder holding every file of CHECKPOINT_FILES is complete. It is then swapped
in with renames: `<name>` -> `<name>.old` (only when `<name>` is complete), the temp folder ->
`<name>`, then `<name>.old` is deleted; a complete folder is deleted only while a newer or equal
complete one exists, and its marker goes first. So at every instant one of `<name>`,
`<name>.old` or a finished temp folder is complete, whatever the sequence of kills.
`recover_checkpoint` (on resume) finishes a publication a kill interrupted and `find_checkpoint`
picks the newest complete one: a kill costs at most the steps since the last checkpoint whose
marker was written. `moedp.run_folder` (eval, serve, analyze) reads `<name>` or `<name>.old`.
The tensor files carry checksums (policy/checkpoint.py).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError

from moedp.atomic import (
    alive,
    announce,
    fsync_dir,
    fsync_tree,
    remove_tree,
    replace,
    tmp_owner,
    tmp_path_for,
    unlink,
)
from moedp.policy.checkpoint import CheckpointError, load_tensors, read_json, save_tensors
from moedp.run_folder import LATEST

COMPLETE_MARKER = "train_state.json"  # written last: a directory without it is incomplete
CHECKPOINT_FILES = (
    "policy/config.json",
    "policy/model.safetensors",
    "model.safetensors",
    "optimizer.safetensors",
    COMPLETE_MARKER,
)


def _split_tensors(obj: Any, prefix: str, tensors: dict[str, torch.Tensor]) -> Any:
    """Replace every tensor inside `obj` by {"__tensor__": name}, collecting it in `tensors`."""
    if isinstance(obj, torch.Tensor):
        tensors[prefix] = obj.detach().cpu().contiguous()
        return {"__tensor__": prefix}
    if isinstance(obj, dict):
        return {str(k): _split_tensors(v, f"{prefix}.{k}", tensors) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_split_tensors(v, f"{prefix}.{i}", tensors) for i, v in enumerate(obj)]
    return obj


def _join_tensors(obj: Any, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__tensor__"}:
            return tensors[obj["__tensor__"]]
        return {k: _join_tensors(v, tensors) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_join_tensors(v, tensors) for v in obj]
    return obj


def is_complete(directory: Path) -> bool:
    """Every file of a training checkpoint is there (the marker is written after the others)."""
    return Path(directory).is_dir() and all((Path(directory) / f).is_file() for f in CHECKPOINT_FILES)


def save_training_checkpoint(
    directory: Path, ema_policy, model_state: dict, optimizer_state: dict, train_state: dict[str, Any]
) -> None:
    """Write and publish a checkpoint (see the module docstring). A write that fails (disk full,
    read-only folder) removes its temp folder, keeps the previous checkpoint and raises a
    CheckpointError naming the folder."""
    directory = Path(directory)
    tmp = tmp_path_for(directory)
    try:
        directory.parent.mkdir(parents=True, exist_ok=True)
        remove_tree(tmp)  # this process's own leftover (a recovered one was published on resume)
        tmp.mkdir()
        ema_policy.save_pretrained(tmp / "policy")
        save_tensors(tmp / "model.safetensors", model_state)
        optim_tensors: dict[str, torch.Tensor] = {}
        optim_meta = _split_tensors(optimizer_state, "optim", optim_tensors)
        save_tensors(tmp / "optimizer.safetensors", optim_tensors)
        fsync_tree(tmp)  # the data is durable before the marker says it is complete
        marker = tmp / COMPLETE_MARKER
        announce("write", marker)
        with open(marker, "w") as f:
            f.write(json.dumps({**train_state, "optimizer": optim_meta}, indent=1))
            f.flush()
            os.fsync(f.fileno())
        fsync_dir(tmp)
    except BaseException as err:
        remove_tree(tmp)
        if isinstance(err, (OSError, SafetensorError)):
            kept = find_checkpoint(directory.parent, directory.name)
            kept_note = (
                f"{kept.name} (step {_step_of(kept)}) is kept" if kept else "no earlier checkpoint exists"
            )
            raise CheckpointError(
                f"{directory}: could not write the checkpoint ({_io_reason(err)}); the "
                f"partial one was removed, {kept_note}"
            ) from None
        raise
    try:
        _publish(tmp, directory)
    except OSError as err:  # the renames failed: what is on disk is still recoverable on resume
        raise CheckpointError(
            f"{directory}: could not publish the checkpoint ({err.strerror or err}); "
            f"{tmp} holds it, `moedp train --resume` picks it up"
        ) from None


def _io_reason(err: Exception) -> str:
    """'No space left on device' from an OSError or from safetensors' wrapped I/O error."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    match = re.search(r"I/O error: (.*?) \(os error \d+\)", str(err))
    return match.group(1) if match else str(err)


def _old(directory: Path) -> Path:
    return directory.with_name(directory.name + ".old")


def _discard(directory: Path) -> None:
    """Delete a checkpoint folder: its marker first, so that no half-deleted folder looks complete."""
    if not directory.exists():
        return
    if (directory / COMPLETE_MARKER).exists():
        unlink(directory / COMPLETE_MARKER)
        fsync_dir(directory)
    remove_tree(directory)


def _publish(complete: Path, directory: Path) -> None:
    """Make the complete folder `complete` the checkpoint `directory`, keeping a complete copy on
    disk at every instant."""
    old = _old(directory)
    if is_complete(directory):
        _discard(old)  # `directory` is complete: the older copy is not needed
        replace(directory, old)
    elif directory.exists():
        _discard(directory)  # an incomplete leftover; `complete` is complete
    replace(complete, directory)
    fsync_dir(directory.parent)
    _discard(old)


def _step_of(directory: Path) -> int | None:
    try:
        step = json.loads((directory / COMPLETE_MARKER).read_text()).get("step")
    except (OSError, ValueError, RecursionError, AttributeError):
        return None
    return step if isinstance(step, int) and not isinstance(step, bool) and step >= 0 else None


def _candidates(checkpoints: Path, name: str) -> list[tuple[Path, int | None]]:
    """The complete folders that hold checkpoint `name`: itself, its .old twin, finished temp
    folders (in this order of preference), each with its step (None: an unreadable marker)."""
    checkpoints = Path(checkpoints)
    folders = [checkpoints / name, checkpoints / f"{name}.old"]
    if checkpoints.is_dir():
        folders += sorted(p for p in checkpoints.iterdir() if (tmp_owner(p) or ("",))[0] == name)
    return [(p, _step_of(p)) for p in folders if is_complete(p)]


def _newest(candidates: list[tuple[Path, int | None]]) -> Path | None:
    if not candidates:
        return None
    if any(step is None for _, step in candidates):  # let loading name the broken file
        return candidates[0][0]
    best = max(step for _, step in candidates)
    return next(p for p, step in candidates if step == best)


def find_checkpoint(checkpoints: Path, name: str = LATEST) -> Path | None:
    """The newest complete checkpoint `name`: `<name>`, `<name>.old` or a finished temp folder
    whose publication a kill interrupted; None when there is none."""
    return _newest(_candidates(checkpoints, name))


def incomplete_checkpoint_error(checkpoints: Path, name: str = LATEST) -> CheckpointError | None:
    """When no complete checkpoint `name` exists but `<name>` or `<name>.old` does: the error naming
    what it lacks (kills never leave that; a resume from step 0 would silently drop the run's progress)."""
    for folder in (Path(checkpoints) / name, Path(checkpoints) / f"{name}.old"):
        if folder.is_dir() and not is_complete(folder):
            missing = [f for f in CHECKPOINT_FILES if not (folder / f).is_file()]
            return CheckpointError(
                f"{folder}: incomplete training checkpoint (no {', '.join(missing)}); "
                f"restore the files, or delete {folder} to start the run again from step 0"
            )
    return None


def recover_checkpoint(checkpoints: Path, name: str = LATEST) -> list[str]:
    """Finish a publication a kill interrupted, so that `<name>` is the newest complete
    checkpoint again, and delete the complete temp folders it makes redundant. Safe to be
    killed itself (the same renames as a save). Returns one note per change, for the log."""
    checkpoints, directory = Path(checkpoints), Path(checkpoints) / name
    candidates = _candidates(checkpoints, name)
    if any(step is None for _, step in candidates):
        return []  # a marker that cannot be read: change nothing, loading reports it
    newest = _newest(candidates)
    notes = []
    if newest is not None and newest != directory:
        step = dict(candidates)[newest]
        if newest == _old(directory):
            _discard(directory)  # incomplete or older: `newest` is complete
            replace(newest, directory)
            fsync_dir(checkpoints)
        else:
            _publish(newest, directory)
        notes.append(
            f"published {newest.name} (step {step}) as {directory} (a kill interrupted its publication)"
        )
    for path, step in candidates:
        owner = tmp_owner(path)
        if path != newest and owner is not None and not alive(owner[1]):
            _discard(path)
            notes.append(f"removed {path} (step {step}, an older copy than {directory}'s)")
    return notes


def load_training_checkpoint(directory: Path) -> tuple[dict, dict, dict]:
    """-> (model state dict, optimiser state dict, train state). Every value the trainer reads
    is checked: a missing or malformed one is a CheckpointError naming the file and the key."""
    directory = Path(directory)
    path = directory / COMPLETE_MARKER
    if not path.is_file():
        raise CheckpointError(f"{path}: file not found; an incomplete training checkpoint")
    state = read_json(path)
    _check_train_state(state, path)
    model_state, _ = load_tensors(directory / "model.safetensors", finite=True)
    optim_tensors, _ = load_tensors(directory / "optimizer.safetensors")
    try:
        optimizer_state = _join_tensors(state.pop("optimizer"), optim_tensors)
        optimizer_state["state"] = {int(k): v for k, v in optimizer_state["state"].items()}
    except (KeyError, ValueError, TypeError, AttributeError, RecursionError) as e:
        raise CheckpointError(
            f"{path}: 'optimizer' does not describe {directory / 'optimizer.safetensors'} "
            f"({type(e).__name__}: {e})"
        ) from None
    return model_state, optimizer_state, state


def _check_train_state(state: Any, path: Path) -> None:
    def fail(key: str, expected: str) -> None:
        found = "missing" if key not in state else f"{state[key]!r}"[:60]
        raise CheckpointError(f"{path}: '{key}' is {found}; expected {expected}")

    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(state).__name__}")
    for key in ("step", "epoch", "batch_in_epoch", "ema_step"):
        value = state.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            fail(key, "an integer >= 0")
    for key in ("best_score", "wall_time"):
        value = state.get(key)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            fail(key, "a finite number")
    if not isinstance(state.get("history"), list) or not all(isinstance(h, dict) for h in state["history"]):
        fail("history", "a list of evaluation records")
    if not isinstance(state.get("log_window", []), list):
        fail("log_window", "a list")
    if "adaptive" in state and not isinstance(state["adaptive"], dict):
        fail("adaptive", "an object")
    optimizer = state.get("optimizer")
    if not (
        isinstance(optimizer, dict)
        and isinstance(optimizer.get("state"), dict)
        and isinstance(optimizer.get("param_groups"), list)
    ):
        fail("optimizer", "an object with 'state' and 'param_groups' (torch's optimizer state_dict)")


_SIZE_MISMATCH = re.compile(
    r"size mismatch for (\S+): copying a param with shape torch\.Size\(\[(.*?)\]\) "
    r"from checkpoint, the shape in current model is torch\.Size\(\[(.*?)\]\)"
)


def unfit_checkpoint_error(directory: Path, config_path: Path, err: Exception) -> CheckpointError:
    """The one-line error for weights or an optimiser state that do not fit the configured policy
    (torch's message spans lines: the first problems are kept, shapes written short)."""
    problems = [
        f"{name}: [{saved}] saved, [{configured}] configured"
        for name, saved, configured in _SIZE_MISMATCH.findall(str(err))
    ]
    if not problems:
        problems = [
            line.strip()
            for line in str(err).splitlines()
            if line.strip() and not line.startswith("Error(s) in loading state_dict")
        ]
    shown = "; ".join(problems[:3])[:400] + (f"; ... ({len(problems)} problems)" if len(problems) > 3 else "")
    return CheckpointError(
        f"{directory}: does not fit the policy configured in {config_path} ({shown}); "
        "was the config changed after the run started?"
    )
