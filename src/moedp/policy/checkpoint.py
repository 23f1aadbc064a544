"""Policy checkpoints: `model.safetensors` (weights, normaliser statistics included) beside
`config.json`. Loading never unpickles; every way a checkpoint can be wrong gets a message
that names the file and what differs.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from moedp.atomic import atomic_path

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
FORMAT = "moedp-policy/1"


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupted or from another configuration."""


def save_checkpoint(directory: str | Path, config: dict, state_dict: dict[str, torch.Tensor]) -> None:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    # no sort_keys: the order of encoder.lowdim is the order features are concatenated in
    config_json = json.dumps(config, indent=2)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    # The weights carry a copy of their config, so a config.json swapped in from another run is caught.
    with atomic_path(directory / WEIGHTS_FILE) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT, "config": config_json})
    with atomic_path(directory / CONFIG_FILE) as tmp:
        tmp.write_text(config_json + "\n")


def load_checkpoint(directory: str | Path) -> tuple[dict, dict[str, torch.Tensor]]:
    """Return (config dict, state dict) after checking the two files belong together."""
    directory = Path(directory)
    config_path, weights_path = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    for path in (config_path, weights_path):
        if not path.is_file():
            raise CheckpointError(f"{path}: file not found (a policy checkpoint has {CONFIG_FILE} and {WEIGHTS_FILE})")
    try:
        config = json.loads(config_path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{config_path}: not valid JSON ({e})") from None
    try:
        with safe_open(str(weights_path), framework="pt") as f:
            metadata = f.metadata() or {}
            state = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, RuntimeError) as e:
        raise CheckpointError(f"{weights_path}: not a readable safetensors file, truncated or corrupted? ({e})") from None
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{weights_path}: format {metadata.get('format')!r}, expected {FORMAT!r}")
    saved_config = json.loads(metadata["config"])
    differences = _diff(saved_config, config)
    if differences:
        raise CheckpointError(
            f"{config_path} does not match the configuration stored in {weights_path}: " + "; ".join(differences[:10])
        )
    return config, state


def check_state_dict(expected: dict[str, torch.Tensor], found: dict[str, torch.Tensor], source: str) -> None:
    """Raise naming every missing, unexpected or mis-shaped tensor."""
    problems = [f"missing {k}" for k in expected if k not in found]
    problems += [f"unexpected {k}" for k in found if k not in expected]
    problems += [
        f"{k}: shape {tuple(found[k].shape)}, model expects {tuple(v.shape)}"
        for k, v in expected.items() if k in found and found[k].shape != v.shape
    ]
    if problems:
        shown = "; ".join(problems[:10]) + (f"; ... ({len(problems)} problems)" if len(problems) > 10 else "")
        raise CheckpointError(f"{source}: weights do not fit the configured policy: {shown}")


def _diff(a, b, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        if set(a) == set(b) and list(a) != list(b):
            out.append(f"{path or 'config'}: keys in order {list(a)} in the weights vs {list(b)} in config.json")
        for key in sorted(set(a) | set(b)):
            sub = f"{path}.{key}" if path else key
            if key not in a or key not in b:
                out.append(f"{sub} only in {'config.json' if key in b else 'the weights'}")
            else:
                out += _diff(a[key], b[key], sub)
        return out
    return [] if a == b else [f"{path}: {a!r} in the weights vs {b!r} in config.json"]
