"""Training windows over demonstration files: To observations and H actions per sample.

Windows follow Diffusion Policy's sampler: a window may start up to To-1 steps before an
episode (pad_before) and end up to Ta-1 steps after it (pad_after); out-of-range steps repeat
the first / last step. All demos are loaded into memory once (images stay uint8), so a sample
is a gather, and DataLoader workers only slice arrays.

Works on our files and on robomimic / MimicGen files (same layout); `key_map` maps a policy's
observation key to the key in the file, e.g. {"robot0_eef_pos": "eef_pos"}.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from moedp.data.hdf5 import DatasetError, DemoFile, train_valid_split


@dataclass
class Episodes:
    """Concatenated per-step arrays of many demos, with each demo's [start, end) rows."""

    obs: dict[str, np.ndarray]
    actions: np.ndarray
    bounds: np.ndarray  # (E, 2) int64
    names: list[str]  # demo names, in order
    continued: np.ndarray | None = (
        None  # (E,) bool: the episode went on after the demo's end (None: none did)
    )


def load_episodes(
    path: str | Path,
    lowdim: Mapping[str, int],
    cameras: Sequence[str] = (),
    image_size: tuple[int, int] = (84, 84),
    action_dim: int = 7,
    key_map: Mapping[str, str] | None = None,
    demos: Sequence[str] | None = None,
) -> Episodes:
    """Read the listed demos (all when None) of a file, checking keys and shapes against the policy's;
    errors name the config option (policy.encoder.lowdim / cameras / image_size, policy.action_dim,
    data.key_map) that disagrees with the file."""
    key_map = dict(key_map or {})
    obs: dict[str, list[np.ndarray]] = {k: [] for k in (*lowdim, *cameras)}
    file_keys = {key: key_map.get(key, key) for key in obs}
    actions, bounds, names, continued, row = [], [], [], [], 0
    with DemoFile(path) as f:
        for demo in demos if demos is not None else f.demos:
            check_obs_keys(f, demo, lowdim, cameras, key_map)
            data = f.read_demo(demo, obs_keys=list(file_keys.values()))
            length = len(data["actions"])
            if data["actions"].ndim != 2 or data["actions"].shape[1] != action_dim:
                raise DatasetError(
                    f"{path}: 'data/{demo}/actions' has shape {data['actions'].shape}, "
                    f"policy.action_dim is {action_dim}"
                )
            for key, file_key in file_keys.items():
                value = data["obs"][file_key]
                if key in lowdim:
                    if value.shape != (length, lowdim[key]):
                        raise DatasetError(
                            f"{path}: 'data/{demo}/obs/{file_key}' has shape {value.shape}, "
                            f"policy.encoder.lowdim[{key!r}] is {lowdim[key]} (-1 reads it from the data)"
                        )
                elif value.shape != (length, *image_size, 3):
                    raise DatasetError(
                        f"{path}: 'data/{demo}/obs/{file_key}' has shape {value.shape}, "
                        f"policy.encoder.image_size is {tuple(image_size)} (frames (T, H, W, 3) uint8)"
                    )
                obs[key].append(value if key in cameras else value.astype(np.float32))
            actions.append(data["actions"].astype(np.float32))
            bounds.append((row, row + length))
            names.append(demo)
            continued.append(f.continued(demo))
            row += length
    if not bounds:
        raise DatasetError(f"{path}: no demos selected")
    return Episodes(
        {k: np.concatenate(v) for k, v in obs.items()},
        np.concatenate(actions),
        np.asarray(bounds, dtype=np.int64),
        names,
        np.asarray(continued, dtype=bool),
    )


def check_obs_keys(
    f: DemoFile,
    demo: str,
    lowdim: Iterable[str],
    cameras: Iterable[str],
    key_map: Mapping[str, str] | None = None,
) -> None:
    """Every policy key (through `key_map`) is an obs key of `demo`; the error names the option."""
    key_map = dict(key_map or {})
    available = f.obs_keys(demo)
    for option, keys in (("policy.encoder.lowdim", lowdim), ("policy.encoder.cameras", cameras)):
        for key in keys:
            file_key = key_map.get(key, key)
            if file_key in available:
                continue
            where = f"'data/{demo}/obs' (it has {', '.join(available)})"
            if file_key != key:
                raise DatasetError(
                    f"{f.path}: data.key_map maps {option} key {key!r} to {file_key!r}, "
                    f"which is not in {where}"
                )
            raise DatasetError(
                f"{f.path}: {option} key {key!r} is not in {where}; name the file's key "
                f"with --set 'data.key_map={{\"{key}\": \"FILE_KEY\"}}'"
            )


def window_starts(
    bounds: np.ndarray, horizon: int, pad_before: int, pad_after: int, continued: np.ndarray | None = None
) -> np.ndarray:
    """(episode index, first step) of every window, Diffusion Policy's padding included. After a
    demo whose episode went on (``continued``) nothing is padded: repeating its last action
    would teach the policy to stop where the expert did not."""
    starts = []
    for e, (begin, end) in enumerate(bounds):
        length = end - begin
        after = 0 if continued is not None and continued[e] else pad_after
        first, last = -pad_before, length - horizon + after
        starts.extend((e, s) for s in range(first, max(first, last) + 1))
    return np.asarray(starts, dtype=np.int64)


class SequenceDataset(torch.utils.data.Dataset):
    """Samples {"obs": {key: (To, ...)}, "action": (H, Da)} windows from `Episodes`."""

    def __init__(self, episodes: Episodes, horizon: int, n_obs_steps: int, n_action_steps: int):
        self.episodes = episodes
        self.horizon, self.n_obs_steps = horizon, n_obs_steps
        self.windows = window_starts(
            episodes.bounds, horizon, n_obs_steps - 1, n_action_steps - 1, episodes.continued
        )

    def __len__(self) -> int:
        return len(self.windows)

    def rows(self, index: int) -> np.ndarray:
        """The H global row indices of window `index`, edge-padded inside its episode."""
        episode, start = self.windows[index]
        begin, end = self.episodes.bounds[episode]
        return np.clip(np.arange(start, start + self.horizon), 0, end - begin - 1) + begin

    def __getitem__(self, index: int) -> dict:
        rows = self.rows(index)
        obs_rows = rows[: self.n_obs_steps]
        return {
            "obs": {k: torch.from_numpy(v[obs_rows]) for k, v in self.episodes.obs.items()},
            "action": torch.from_numpy(self.episodes.actions[rows]),
        }

    def __getitems__(self, indices: Sequence[int]) -> dict:
        """A whole batch in one gather per key (what DataLoader calls when it exists): equal to
        stacking `__getitem__` samples, without B Python calls and a collate (~20 % of a small
        MLP's training step at batch 256)."""
        episode, start = self.windows[np.asarray(indices, dtype=np.int64)].T
        begin, end = self.episodes.bounds[episode].T
        offsets = np.arange(self.horizon)
        rows = np.clip(start[:, None] + offsets, 0, (end - begin - 1)[:, None]) + begin[:, None]  # (B, H)
        obs_rows = rows[:, : self.n_obs_steps]
        return {
            "obs": {k: torch.from_numpy(v[obs_rows]) for k, v in self.episodes.obs.items()},
            "action": torch.from_numpy(self.episodes.actions[rows]),
        }

    def normalizer_stats(self) -> dict[str, dict[str, np.ndarray]]:
        """Min/max per low-dim key and for actions over every step of the loaded demos."""
        stats = {
            k: {"min": v.min(0), "max": v.max(0)} for k, v in self.episodes.obs.items() if v.dtype != np.uint8
        }
        stats["action"] = {"min": self.episodes.actions.min(0), "max": self.episodes.actions.max(0)}
        return stats


AUTO_FILTER_KEY = "auto"  # data.filter_key default: mask/train when the file has it, else every demo


def split_demos(
    path: str | Path, num_demos: int | None, valid_fraction: float, seed: int, filter_key: str | None = None
) -> tuple[list[str], list[str]]:
    """(train, validation) demo names. filter_key: robomimic's ``mask/<key>`` to train on (None: every
    demo; AUTO_FILTER_KEY: "train" when the file has it); training on mask/train holds out mask/valid
    for validation. Then the first `num_demos` (None: all); valid_fraction > 0 splits those anew
    instead."""
    with DemoFile(path) as f:
        if filter_key == AUTO_FILTER_KEY:
            filter_key = "train" if "train" in f.filter_keys else None
        names = f.mask(filter_key) if filter_key else f.demos
        held_out = f.mask("valid") if filter_key == "train" and "valid" in f.filter_keys else []
    where = f"'mask/{filter_key}' holds" if filter_key else "the file has"
    if not names:
        raise DatasetError(f"{path}: data.filter_key {filter_key!r}: 'mask/{filter_key}' lists no demos")
    if num_demos is not None:
        if num_demos > len(names):
            raise DatasetError(f"{path}: --num-demos {num_demos} requested, {where} {len(names)} demos")
        names = names[:num_demos]
    if valid_fraction > 0:
        return train_valid_split(names, valid_fraction, seed)
    return names, held_out


def resolve_lowdim(
    path: str | Path,
    lowdim: Mapping[str, int],
    key_map: Mapping[str, str] | None = None,
    infer: int = -1,
    cameras: Sequence[str] = (),
) -> dict[str, int]:
    """Fill sizes marked `infer` from the first demo of the file (e.g. a task's `object` vector),
    after checking that it has every low-dim and camera key."""
    with DemoFile(path) as f:
        demo = f.demos[0]
        check_obs_keys(f, demo, lowdim, cameras, key_map)
        shapes = f.obs_shapes(demo)
    key_map = dict(key_map or {})
    return {
        key: int(np.prod(shapes[key_map.get(key, key)])) if dim == infer else dim
        for key, dim in lowdim.items()
    }


def action_dim_of(path: str | Path) -> int:
    """Size of the first demo's actions (T, A)."""
    with DemoFile(path) as f:
        demo = f.demos[0]
        shape = f.step_shape(demo, "actions")
    if len(shape) != 1:
        raise DatasetError(f"{path}: 'data/{demo}/actions' has per-step shape {shape}, expected (A,)")
    return int(shape[0])
