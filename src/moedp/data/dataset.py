"""Training windows over demonstration files: To observations and H actions per sample.

Windows follow Diffusion Policy's sampler: a window may start up to To-1 steps before an
episode (pad_before) and end up to Ta-1 steps after it (pad_after); out-of-range steps repeat
the first / last step. All demos are loaded into memory once (images stay uint8), so a sample
is a gather, and DataLoader workers only slice arrays.

Works on our files and on robomimic / MimicGen files (same layout); `key_map` maps a policy's
observation key to the key in the file, e.g. {"object": "object-state"}.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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


def load_episodes(
    path: str | Path,
    lowdim: Mapping[str, int],
    cameras: Sequence[str] = (),
    image_size: tuple[int, int] = (84, 84),
    action_dim: int = 7,
    key_map: Mapping[str, str] | None = None,
    demos: Sequence[str] | None = None,
) -> Episodes:
    """Read the listed demos (all when None) of a file, checking keys and shapes against the policy's."""
    key_map = dict(key_map or {})
    obs: dict[str, list[np.ndarray]] = {k: [] for k in (*lowdim, *cameras)}
    actions, bounds, names, row = [], [], [], 0
    with DemoFile(path) as f:
        for demo in (demos if demos is not None else f.demos):
            data = f.read_demo(demo)
            length = len(data["actions"])
            if data["actions"].ndim != 2 or data["actions"].shape[1] != action_dim:
                raise DatasetError(f"{path}: 'data/{demo}/actions' has shape {data['actions'].shape}, "
                                   f"expected (T, {action_dim})")
            for key in obs:
                file_key = key_map.get(key, key)
                if file_key not in data["obs"]:
                    raise DatasetError(f"{path}: missing key 'data/{demo}/obs/{file_key}'"
                                       + (f" (policy key {key!r})" if file_key != key else "")
                                       + f"; the file has {sorted(data['obs'])}")
                value = data["obs"][file_key]
                expected = (length, lowdim[key]) if key in lowdim else (length, *image_size, 3)
                if value.shape != expected:
                    raise DatasetError(f"{path}: 'data/{demo}/obs/{file_key}' has shape {value.shape}, "
                                       f"the policy config expects {expected}")
                obs[key].append(value if key in cameras else value.astype(np.float32))
            actions.append(data["actions"].astype(np.float32))
            bounds.append((row, row + length))
            names.append(demo)
            row += length
    if not bounds:
        raise DatasetError(f"{path}: no demos selected")
    return Episodes({k: np.concatenate(v) for k, v in obs.items()}, np.concatenate(actions),
                    np.asarray(bounds, dtype=np.int64), names)


def window_starts(bounds: np.ndarray, horizon: int, pad_before: int, pad_after: int) -> np.ndarray:
    """(episode index, first step) of every window, Diffusion Policy's padding included."""
    starts = []
    for e, (begin, end) in enumerate(bounds):
        length = end - begin
        first, last = -pad_before, length - horizon + pad_after
        starts.extend((e, s) for s in range(first, max(first, last) + 1))
    return np.asarray(starts, dtype=np.int64)


class SequenceDataset(torch.utils.data.Dataset):
    """Samples {"obs": {key: (To, ...)}, "action": (H, Da)} windows from `Episodes`."""

    def __init__(self, episodes: Episodes, horizon: int, n_obs_steps: int, n_action_steps: int):
        self.episodes = episodes
        self.horizon, self.n_obs_steps = horizon, n_obs_steps
        self.windows = window_starts(episodes.bounds, horizon, n_obs_steps - 1, n_action_steps - 1)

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
        stats = {k: {"min": v.min(0), "max": v.max(0)} for k, v in self.episodes.obs.items() if v.dtype != np.uint8}
        stats["action"] = {"min": self.episodes.actions.min(0), "max": self.episodes.actions.max(0)}
        return stats


def split_demos(path: str | Path, num_demos: int | None, valid_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """The first `num_demos` demos of a file (all when None), split into train / validation."""
    with DemoFile(path) as f:
        names = f.demos
    if num_demos is not None:
        if num_demos > len(names):
            raise DatasetError(f"{path}: --num-demos {num_demos} requested, the file has {len(names)} demos")
        names = names[:num_demos]
    if valid_fraction <= 0:
        return names, []
    return train_valid_split(names, valid_fraction, seed)


def resolve_lowdim(path: str | Path, lowdim: Mapping[str, int], key_map: Mapping[str, str] | None = None,
                   infer: int = -1) -> dict[str, int]:
    """Fill sizes marked `infer` from the first demo of the file (e.g. a task's `object` vector)."""
    key_map = dict(key_map or {})
    with DemoFile(path) as f:
        first = f.read_demo(f.demos[0])["obs"]
    out = {}
    for key, dim in lowdim.items():
        if dim == infer:
            file_key = key_map.get(key, key)
            if file_key not in first:
                raise DatasetError(f"{path}: missing key 'data/{f.demos[0]}/obs/{file_key}'; the file has {sorted(first)}")
            dim = int(np.prod(first[file_key].shape[1:]))
        out[key] = dim
    return out
