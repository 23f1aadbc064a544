"""Training checkpoints: everything needed to continue a run exactly, without pickle.

    checkpoints/<name>/
      policy/                  EMA weights as a DiffusionPolicy checkpoint (what evaluation loads)
      model.safetensors        the trained (non-EMA) weights
      optimizer.safetensors    optimiser tensors (AdamW moments, step counts)
      train_state.json         step, epoch, position in the epoch, EMA step, optimiser scalars, history

A checkpoint directory is written beside its final place, fsynced, and swapped in with
renames; the previous one is kept as `<name>.old` until the swap is done, so a SIGKILL at any
moment leaves at least one complete checkpoint. `find_checkpoint` (resume) and
`moedp.run_folder` (eval, serve, analyze) pick it up. The tensor files carry checksums (policy/checkpoint.py).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch

from moedp.atomic import fsync_dir, fsync_tree, tmp_path_for
from moedp.policy.checkpoint import CheckpointError, load_tensors, save_tensors
from moedp.run_folder import LATEST

COMPLETE_MARKER = "train_state.json"  # written last: a directory without it is incomplete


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


def save_training_checkpoint(directory: Path, ema_policy, model_state: dict, optimizer_state: dict,
                             train_state: dict[str, Any]) -> None:
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_for(directory)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    ema_policy.save_pretrained(tmp / "policy")
    save_tensors(tmp / "model.safetensors", model_state)
    optim_tensors: dict[str, torch.Tensor] = {}
    optim_meta = _split_tensors(optimizer_state, "optim", optim_tensors)
    save_tensors(tmp / "optimizer.safetensors", optim_tensors)
    (tmp / COMPLETE_MARKER).write_text(json.dumps({**train_state, "optimizer": optim_meta}, indent=1))
    fsync_tree(tmp)  # durable before the renames publish it
    old = directory.with_name(directory.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if directory.exists():
        os.replace(directory, old)
    os.replace(tmp, directory)
    fsync_dir(directory.parent)
    shutil.rmtree(old, ignore_errors=True)


def find_checkpoint(checkpoints: Path, name: str = LATEST) -> Path | None:
    """The complete checkpoint `name`, or its `.old` twin when a swap was interrupted."""
    for candidate in (checkpoints / name, checkpoints / f"{name}.old"):
        if (candidate / COMPLETE_MARKER).is_file():
            return candidate
    return None


def load_training_checkpoint(directory: Path) -> tuple[dict, dict, dict]:
    """-> (model state dict, optimiser state dict, train state)."""
    directory = Path(directory)
    try:
        state = json.loads((directory / COMPLETE_MARKER).read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{directory}: incomplete or corrupted training checkpoint ({e})") from None
    model_state, _ = load_tensors(directory / "model.safetensors", finite=True)
    optim_tensors, _ = load_tensors(directory / "optimizer.safetensors")
    optimizer_state = _join_tensors(state.pop("optimizer"), optim_tensors)
    optimizer_state["state"] = {int(k): v for k, v in optimizer_state["state"].items()}
    return model_state, optimizer_state, state
