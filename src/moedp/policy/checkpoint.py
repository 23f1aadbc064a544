"""Policy checkpoints: `model.safetensors` (weights, normaliser statistics included) beside
`config.json`. Loading never unpickles; every way a checkpoint can be wrong gets a message
that names the file and what differs. Every safetensors file moedp writes carries a SHA-256
of its tensors (metadata "sha256"), verified on load, so a flipped byte in the tensor data
is caught; a policy whose weights hold NaN or inf is refused.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from moedp.atomic import atomic_path
from moedp.errors import CheckpointError  # the base of every checkpoint error (moedp.errors)

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
FORMAT = "moedp-policy/1"
# Keys a policy config must spell out: their defaults would silently give another policy
# (the denoiser's weights fit any horizon, so a missing `horizon` would not show in the shapes).
REQUIRED_CONFIG_KEYS = ("action_dim", "horizon", "n_obs_steps", "n_action_steps", "encoder")


def tensor_checksum(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 over every tensor's name, dtype, shape and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy())
    return digest.hexdigest()


def parse_json(text: str, source: str):
    """json.loads; invalid or absurdly nested JSON is a CheckpointError naming `source`."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{source}: not valid JSON ({e})") from None
    except RecursionError:
        raise CheckpointError(f"{source}: JSON nested too deeply to be a moedp file") from None


def read_json(path: str | Path):
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: cannot be read ({getattr(e, 'strerror', None) or e})") from None
    return parse_json(text, str(path))


def save_tensors(
    path: str | Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None = None
) -> None:
    """safetensors file with the tensors' checksum in its metadata (write it to a temporary path)."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    save_file(tensors, str(path), metadata={**(metadata or {}), "sha256": tensor_checksum(tensors)})


def load_tensors(path: str | Path, finite: bool = False) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """(tensors, metadata) after verifying the checksum (files without one, written before it
    existed, load as they are) and, with `finite`, that no float tensor holds NaN or inf."""
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, RuntimeError) as e:
        raise CheckpointError(
            f"{path}: not a readable safetensors file, truncated or corrupted? ({e})"
        ) from None
    if "sha256" in metadata and tensor_checksum(tensors) != metadata["sha256"]:
        raise CheckpointError(
            f"{path}: the tensor data does not match its checksum (corrupted on disk or in transit)"
        )
    if finite:
        bad = [k for k, v in tensors.items() if v.is_floating_point() and not bool(v.isfinite().all())]
        if bad:
            raise CheckpointError(
                f"{path}: non-finite values (NaN or inf) in {len(bad)} tensor(s): {', '.join(bad[:5])}"
                f"{' ...' if len(bad) > 5 else ''}; a diverged run? use an earlier checkpoint"
            )
    return tensors, metadata


def save_checkpoint(directory: str | Path, config: dict, state_dict: dict[str, torch.Tensor]) -> None:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    # no sort_keys: the order of encoder.lowdim is the order features are concatenated in
    config_json = json.dumps(config, indent=2)
    # The weights carry a copy of their config, so a config.json swapped in from another run is caught.
    with atomic_path(directory / WEIGHTS_FILE) as tmp:
        save_tensors(tmp, state_dict, {"format": FORMAT, "config": config_json})
    with atomic_path(directory / CONFIG_FILE) as tmp:
        tmp.write_text(config_json + "\n")


def load_checkpoint(directory: str | Path) -> tuple[dict, dict[str, torch.Tensor]]:
    """Return (config dict, state dict) after checking the two files belong together."""
    directory = Path(directory)
    config_path, weights_path = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    for path in (config_path, weights_path):
        if not path.is_file():
            raise CheckpointError(
                f"{path}: file not found (a policy checkpoint has {CONFIG_FILE} and {WEIGHTS_FILE})"
            )
    config = read_json(config_path)
    state, metadata = load_tensors(weights_path, finite=True)
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{weights_path}: format {metadata.get('format')!r}, expected {FORMAT!r}")
    if "config" not in metadata:
        raise CheckpointError(
            f"{weights_path}: its metadata holds no 'config' (the policy config the "
            "weights were saved with); not written by moedp's save_pretrained?"
        )
    saved_config = parse_json(metadata["config"], f"{weights_path}: metadata 'config'")
    for source, value in ((config_path, config), (f"{weights_path}: metadata 'config'", saved_config)):
        if not isinstance(value, dict):
            raise CheckpointError(
                f"{source}: expected a JSON object (a policy config), got {type(value).__name__}"
            )
    missing = [key for key in REQUIRED_CONFIG_KEYS if key not in config]
    if missing:
        raise CheckpointError(
            f"{config_path}: no {', '.join(repr(k) for k in missing)}; a policy config "
            f"gives {', '.join(REQUIRED_CONFIG_KEYS)} (a default would silently make another "
            "policy)"
        )
    try:
        differences = _diff(saved_config, config)
    except RecursionError:
        raise CheckpointError(f"{config_path}: nested too deeply to be a policy config") from None
    if differences:
        raise CheckpointError(
            f"{config_path} does not match the configuration stored in {weights_path}: "
            + "; ".join(differences[:10])
        )
    return config, state


def check_state_dict(expected: dict[str, torch.Tensor], found: dict[str, torch.Tensor], source: str) -> None:
    """Raise naming every missing, unexpected or mis-shaped tensor."""
    problems = [f"missing {k}" for k in expected if k not in found]
    problems += [f"unexpected {k}" for k in found if k not in expected]
    problems += [
        f"{k}: shape {tuple(found[k].shape)}, model expects {tuple(v.shape)}"
        for k, v in expected.items()
        if k in found and found[k].shape != v.shape
    ]
    if problems:
        shown = "; ".join(problems[:10]) + (f"; ... ({len(problems)} problems)" if len(problems) > 10 else "")
        raise CheckpointError(f"{source}: weights do not fit the configured policy: {shown}")


def _diff(a, b, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        if set(a) == set(b) and list(a) != list(b):
            out.append(
                f"{path or 'config'}: keys in order {list(a)} in the weights vs {list(b)} in config.json"
            )
        for key in sorted(set(a) | set(b)):
            sub = f"{path}.{key}" if path else key
            if key not in a or key not in b:
                out.append(f"{sub} only in {'config.json' if key in b else 'the weights'}")
            else:
                out += _diff(a[key], b[key], sub)
        return out
    return [] if a == b else [f"{path}: {a!r} in the weights vs {b!r} in config.json"]
