"""Demonstration files in robomimic's hdf5 layout, plus per-step subtask labels.

Layout (see docs/data.md for dtypes and shapes)::

    data/                      attrs: total (int), env_args (JSON str), subtask_names (JSON str)
      demo_<i>/                attrs: num_samples (int); continued (bool, ours, optional): the episode went
                               on, unrecorded, after this demo's last step (`moedp collect --skill-starts`)
        obs/<key>              (T, ...) low-dim float64, or images (T, H, W, 3) uint8 (gzip, 1-frame chunks)
        actions                (T, A) float64
        rewards                (T,) float64
        dones                  (T,) int64, 1 on the last step
        states                 (T, S) float64, flat MuJoCo state
        subtask                (T,) int64, index of the subtask being worked on
        datagen_info/subtask_term_signals/<subtask_name>   (T,) int64 0/1
    mask/train, mask/valid     demo names as byte strings (robomimic filter keys, 90/10 split)

Step convention: everything at index t describes the moment *before* actions[t] is applied:
obs[t] and states[t] are what the policy saw, subtask[t] is the index of the first unfinished
subtask then. A subtask's term signal is 1 from the first step at which it is done (MimicGen:
a subtask's segment ends where its signal first turns 1), so it is derived from the labels:
signal_k[t] = 1 iff max(subtask[:t+1]) > k. The last subtask finishes with the demo's last
action, so it has no term signal (as in MimicGen, where the final subtask has none).

Writing is atomic: everything goes to ``<out>.tmp`` beside the target and is renamed over it
only when complete; an error or Ctrl-C removes the temp file.

This module imports h5py and numpy only (no robosuite), so datasets read anywhere.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from moedp.errors import DataError

# Per-step arrays every demo written by us carries; the reader requires only obs and actions
# so that plain robomimic datasets (no subtask labels) still read.
STEP_KEYS = ("actions", "rewards", "dones", "states", "subtask")
REQUIRED_READ_KEYS = ("obs", "actions")
TERM_SIGNALS_KEY = "datagen_info/subtask_term_signals"
FINAL_SUBTASK = "final"  # name of the last subtask of a file labelled by term signals only (it has no signal)
IMAGE_GZIP_LEVEL = 4  # robomimic's image datasets use gzip; 4 is near max ratio at half the time


class DatasetError(DataError):
    """A dataset file is unreadable or lacks something; the message names file and key."""


def subtask_term_signals(subtask: np.ndarray, subtask_names: Sequence[str]) -> dict[str, np.ndarray]:
    """MimicGen-style 0/1 signals per subtask (all but the last), latched from first completion."""
    reached = np.maximum.accumulate(np.asarray(subtask, dtype=np.int64))
    return {name: (reached > k).astype(np.int64) for k, name in enumerate(subtask_names[:-1])}


def labels_from_term_signals(
    signals: Mapping[str, np.ndarray], order: Sequence[str], length: int
) -> np.ndarray:
    """Per-step subtask indices from term signals, the inverse of `subtask_term_signals`: subtask k
    ends at the first step (not before subtask k-1 ends) at which signal `order[k]` is 1; a
    signal that never turns 1 leaves the rest of the demo in its subtask."""
    labels = np.zeros(length, dtype=np.int64)
    boundary = 0
    for k, name in enumerate(order):
        hits = np.flatnonzero(np.asarray(signals[name]).reshape(-1)[boundary:length] > 0)
        if not len(hits):
            break
        boundary += int(hits[0])
        labels[boundary:] = k + 1
    return labels


def demo_sort_key(name: str) -> tuple[int, int, str]:
    """Order demo_2 before demo_10 (robomimic sorts by the integer suffix too)."""
    match = re.fullmatch(r"demo_(\d+)", name)
    return (0, int(match.group(1)), "") if match else (1, 0, name)


def train_valid_split(
    names: Sequence[str], valid_fraction: float = 0.1, seed: int = 0
) -> tuple[list[str], list[str]]:
    """Deterministic split; at least one validation demo once there are two demos."""
    n = len(names)
    n_valid = max(1, round(valid_fraction * n)) if n >= 2 else 0
    valid_idx = set(np.random.default_rng(seed).permutation(n)[:n_valid].tolist())
    train = [name for i, name in enumerate(names) if i not in valid_idx]
    valid = [name for i, name in enumerate(names) if i in valid_idx]
    return train, valid


class DatasetWriter:
    """Write demos one by one into ``path`` atomically. Use as a context manager::

    with DatasetWriter(out, env_args, subtask_names) as writer:
        writer.add_demo(episode)   # dict with obs (dict), actions, rewards, dones, states, subtask
    """

    def __init__(
        self,
        path: str | os.PathLike,
        env_args: Mapping[str, Any],
        subtask_names: Sequence[str],
        valid_fraction: float = 0.1,
    ):
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self.subtask_names = list(subtask_names)
        self.valid_fraction = valid_fraction
        self.demo_names: list[str] = []
        self._total = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.tmp_path, "w")
        self._data = self._file.create_group("data")
        self._data.attrs["env_args"] = json.dumps(dict(env_args))
        self._data.attrs["subtask_names"] = json.dumps(self.subtask_names)

    def add_demo(self, demo: Mapping[str, Any], continued: bool = False) -> str:
        """Append one episode (``continued``: a stretch of one, which went on unrecorded after its
        last step); returns its name (demo_<i>, i counting from 0)."""
        arrays = _check_demo(demo, len(self.subtask_names))
        name = f"demo_{len(self.demo_names)}"
        group = self._data.create_group(name)
        steps = len(arrays["actions"])
        group.attrs["num_samples"] = steps
        if continued:
            group.attrs["continued"] = True
        for key, value in arrays["obs"].items():
            if value.dtype == np.uint8 and value.ndim == 4:  # (T, H, W, C) camera frames
                group.create_dataset(
                    f"obs/{key}",
                    data=value,
                    chunks=(1, *value.shape[1:]),
                    compression="gzip",
                    compression_opts=IMAGE_GZIP_LEVEL,
                )
            else:
                group.create_dataset(f"obs/{key}", data=value)
        for key in STEP_KEYS:
            group.create_dataset(key, data=arrays[key])
        for sub_name, signal in subtask_term_signals(arrays["subtask"], self.subtask_names).items():
            group.create_dataset(f"{TERM_SIGNALS_KEY}/{sub_name}", data=signal)
        self.demo_names.append(name)
        self._total += steps
        return name

    def close(self) -> None:
        """Finish the file (total, masks) and move it into place."""
        try:
            if not self.demo_names:
                raise DatasetError(f"{self.path}: no demos were added; refusing to write an empty dataset")
            self._data.attrs["total"] = self._total
            train, valid = train_valid_split(self.demo_names, self.valid_fraction)
            self._file.create_dataset("mask/train", data=np.array(train, dtype="S"))
            self._file.create_dataset(
                "mask/valid", data=np.array(valid, dtype="S") if valid else np.zeros(0, dtype="S1")
            )
            self._file.close()
            os.replace(self.tmp_path, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Drop everything written so far."""
        if self._file.id.valid:
            self._file.close()
        self.tmp_path.unlink(missing_ok=True)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # any error, KeyboardInterrupt included: leave nothing half-written
            self.abort()


def write_dataset(
    path: str | os.PathLike,
    demos: Sequence[Mapping[str, Any]],
    env_args: Mapping[str, Any],
    subtask_names: Sequence[str],
) -> list[str]:
    """Write all ``demos`` at once; returns their names."""
    with DatasetWriter(path, env_args, subtask_names) as writer:
        return [writer.add_demo(demo) for demo in demos]


# env_args of `moedp collect`'s random starts: spread (m), skill-start probability, centres
START_KEYS = ("start_spread", "skill_starts", "start_around")


def merge_datasets(inputs: Sequence[str | os.PathLike], out: str | os.PathLike) -> int:
    """Write the demos of ``inputs``, in order, into one new file ``out`` (e.g. demos from home
    beside demos from random starts); returns how many. The files must share the task's subtasks and
    its environment (``env_kwargs``); where each file's demos came from goes into env_args' "merged"."""
    if len(inputs) < 2:
        raise DatasetError(f"give two or more dataset files to merge, got {len(inputs)}")
    files = [DemoFile(path) for path in inputs]
    try:
        first = files[0]
        for f in files[1:]:
            for what, mine, theirs in (
                ("subtask_names", f.subtask_names, first.subtask_names),
                ("env_args.env_kwargs", f.env_args.get("env_kwargs"), first.env_args.get("env_kwargs")),
            ):
                if mine != theirs:
                    raise DatasetError(
                        f"{f.path}: its {what} {mine!r} differ from {first.path}'s {theirs!r}; "
                        "only demos of the same task and environment merge"
                    )
        env_args = {k: v for k, v in first.env_args.items() if k not in START_KEYS}
        env_args["merged"] = [
            {
                "file": f.path.name,
                "demos": len(f.demos),
                **{k: f.env_args[k] for k in START_KEYS if k in f.env_args},
            }
            for f in files
        ]
        with DatasetWriter(out, env_args, first.subtask_names) as writer:
            for f in files:
                for demo in f.demos:
                    try:
                        writer.add_demo(f.read_demo(demo), continued=f.continued(demo))
                    except DatasetError as err:  # name the file: the writer knows only the arrays
                        raise DatasetError(f"{f.path}: {demo}: {err}") from None
            return len(writer.demo_names)
    finally:
        for f in files:
            f.close()


def _check_demo(demo: Mapping[str, Any], num_subtasks: int) -> dict[str, Any]:
    """Convert to stored dtypes and check that every per-step array has the same length."""
    missing = [key for key in ("obs", *STEP_KEYS) if key not in demo]
    if missing:
        raise DatasetError(f"demo lacks {missing}; expected keys obs, {', '.join(STEP_KEYS)}")
    arrays: dict[str, Any] = {
        "actions": np.asarray(demo["actions"], dtype=np.float64),
        "rewards": np.asarray(demo["rewards"], dtype=np.float64),
        "dones": np.asarray(demo["dones"], dtype=np.int64),
        "states": np.asarray(demo["states"], dtype=np.float64),
        "subtask": np.asarray(demo["subtask"], dtype=np.int64),
        "obs": {key: _obs_array(value) for key, value in demo["obs"].items()},
    }
    steps = len(arrays["actions"])
    if steps == 0:
        raise DatasetError("demo has no steps (actions is empty)")
    lengths = {key: len(arrays[key]) for key in STEP_KEYS}
    lengths.update({f"obs/{key}": len(value) for key, value in arrays["obs"].items()})
    wrong = {key: n for key, n in lengths.items() if n != steps}
    if wrong:
        raise DatasetError(f"demo arrays differ in length from actions ({steps} steps): {wrong}")
    labels = arrays["subtask"]
    if labels.min() < 0 or labels.max() >= num_subtasks:
        raise DatasetError(
            f"demo subtask labels span [{labels.min()}, {labels.max()}]; "
            f"expected indices in [0, {num_subtasks - 1}] for {num_subtasks} subtasks"
        )
    return arrays


def _obs_array(value: Any) -> np.ndarray:
    value = np.asarray(value)
    return value if value.dtype == np.uint8 else value.astype(np.float64)


class DemoFile:
    """Read-only view of a dataset file. Use as a context manager::

    with DemoFile("data/hammer_cleanup.hdf5") as f:
        f.env_args, f.demos          # dict, ["demo_0", ...]
        demo = f.read_demo("demo_0")  # {"obs": {...}, "actions": ..., ...}
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such dataset file")
        if self.path.stat().st_size == 0:
            raise DatasetError(f"{self.path}: file is empty (0 bytes); expected an hdf5 dataset")
        if not h5py.is_hdf5(self.path):
            raise DatasetError(f"{self.path}: not an hdf5 file; expected a robomimic-layout hdf5 dataset")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as err:  # right signature but truncated or corrupt
            raise DatasetError(f"{self.path}: cannot be opened as hdf5 ({err})") from None
        self._signal_order: list[str] | None = None

    def _require(self, key: str, where: h5py.Group | None = None) -> Any:
        group = self._file if where is None else where
        if key not in group:
            full_key = f"{group.name.rstrip('/')}/{key}".lstrip("/")
            raise DatasetError(f"{self.path}: missing key '{full_key}'")
        return group[key]

    def continued(self, demo: str) -> bool:
        """Whether the episode went on after `demo`'s last step (no real end there to pad to)."""
        return bool(self._require(f"data/{demo}").attrs.get("continued", False))

    @property
    def demos(self) -> list[str]:
        """Demo names in index order; an error if there are none."""
        names = sorted(self._require("data").keys(), key=demo_sort_key)
        if not names:
            raise DatasetError(f"{self.path}: 'data' holds no demos; the dataset is empty")
        return names

    @property
    def env_args(self) -> dict[str, Any]:
        return self._json_attr("env_args")

    @property
    def subtask_names(self) -> list[str]:
        """data.attrs["subtask_names"]; for a MimicGen file without it, the term signals in the order
        they first turn 1 (median over demos) plus FINAL_SUBTASK, the last subtask, which has none."""
        if "subtask_names" in self._require("data").attrs:
            return self._json_attr("subtask_names")
        return [*self.term_signal_order(), FINAL_SUBTASK]

    def term_signal_order(self) -> list[str]:
        """The datagen_info/subtask_term_signals names, ordered by when they first turn 1."""
        if "subtask_names" in self._require("data").attrs:
            return self.subtask_names[:-1]
        if self._signal_order is None:
            self._signal_order = self._order_term_signals()
        return list(self._signal_order)

    def _order_term_signals(self) -> list[str]:
        onsets: dict[str, list[float]] = {}
        for demo in self.demos:
            group = self._file["data"][demo]
            if TERM_SIGNALS_KEY not in group:
                raise DatasetError(
                    f"{self.path}: no subtask labels: 'data' has no attribute 'subtask_names' and "
                    f"'data/{demo}' no '{TERM_SIGNALS_KEY}' (MimicGen) nor 'subtask' (moedp collect)"
                )
            signals = group[TERM_SIGNALS_KEY]
            if onsets and set(signals) != set(onsets):
                raise DatasetError(
                    f"{self.path}: 'data/{demo}/{TERM_SIGNALS_KEY}' has signals {sorted(signals)}, "
                    f"the demos before it {sorted(onsets)}"
                )
            for name, value in signals.items():
                value = value[()].reshape(-1)
                hits = np.flatnonzero(value > 0)
                onsets.setdefault(name, []).append(hits[0] / len(value) if len(hits) else 1.0)
        return sorted(onsets, key=lambda name: (float(np.median(onsets[name])), name))

    def subtask_labels(self, demo: str) -> np.ndarray:
        """(T,) int64 subtask index per step: the demo's `subtask` array, else (MimicGen) derived
        from its term signals with `labels_from_term_signals`."""
        group = self._require(demo, self._require("data"))
        if "subtask" in group:
            return group["subtask"][()].astype(np.int64)
        if TERM_SIGNALS_KEY not in group:
            raise DatasetError(
                f"{self.path}: 'data/{demo}' has no per-step subtask labels: no 'subtask' "
                f"(moedp collect) and no '{TERM_SIGNALS_KEY}' (MimicGen)"
            )
        signals = {k: v[()] for k, v in group[TERM_SIGNALS_KEY].items()}
        order = self.term_signal_order()
        missing = [name for name in order if name not in signals]
        if missing:
            raise DatasetError(
                f"{self.path}: missing key(s) {[f'data/{demo}/{TERM_SIGNALS_KEY}/{m}' for m in missing]}"
            )
        return labels_from_term_signals(signals, order, len(self._require("actions", group)))

    def _json_attr(self, name: str) -> Any:
        attrs = self._require("data").attrs
        if name not in attrs:
            raise DatasetError(f"{self.path}: missing attribute 'data.attrs[{name!r}]'")
        try:
            return json.loads(attrs[name])
        except (TypeError, json.JSONDecodeError) as err:
            raise DatasetError(
                f"{self.path}: attribute 'data.attrs[{name!r}]' is not valid JSON ({err})"
            ) from None

    @property
    def filter_keys(self) -> list[str]:
        """robomimic filter keys: the names under ``mask/``."""
        return sorted(self._file["mask"]) if "mask" in self._file else []

    def mask(self, filter_key: str = "train") -> list[str]:
        """Demo names under robomimic filter key ``mask/<filter_key>``, in demo order."""
        if filter_key not in self.filter_keys:
            raise DatasetError(
                f"{self.path}: no filter key 'mask/{filter_key}'; the file has "
                f"{', '.join(self.filter_keys) or 'no mask/ group'}"
            )
        names = [
            name.decode() if isinstance(name, bytes) else str(name)
            for name in self._file["mask"][filter_key][()]
        ]
        unknown = sorted(set(names) - set(self.demos))
        if unknown:
            raise DatasetError(f"{self.path}: 'mask/{filter_key}' lists demos not in 'data': {unknown[:5]}")
        return sorted(names, key=demo_sort_key)

    def _demo_group(self, demo: str | int) -> h5py.Group:
        name = f"demo_{demo}" if isinstance(demo, int) else demo
        group = self._require(name, self._require("data"))
        for key in REQUIRED_READ_KEYS:
            self._require(key, group)
        return group

    def obs_keys(self, demo: str | int) -> list[str]:
        return sorted(self._demo_group(demo)["obs"])

    def obs_shapes(self, demo: str | int) -> dict[str, tuple[int, ...]]:
        """Per-step shape of every obs key (read from the metadata, no data)."""
        return {key: tuple(value.shape[1:]) for key, value in self._demo_group(demo)["obs"].items()}

    def step_shape(self, demo: str | int, key: str) -> tuple[int, ...]:
        return tuple(self._require(key, self._demo_group(demo)).shape[1:])

    def read_demo(self, demo: str | int, obs_keys: Sequence[str] | None = None) -> dict[str, Any]:
        """One demo as arrays: obs (dict; only `obs_keys` when given), actions, and whichever of
        rewards, dones, states, subtask and subtask_term_signals (dict) the file has."""
        group = self._demo_group(demo)
        obs = group["obs"]
        keys = list(obs) if obs_keys is None else [k for k in obs_keys if self._require(k, obs) is not None]
        out: dict[str, Any] = {"obs": {key: obs[key][()] for key in keys}}
        for key in STEP_KEYS:
            if key in group:
                out[key] = group[key][()]
        if TERM_SIGNALS_KEY in group:
            out["subtask_term_signals"] = {key: value[()] for key, value in group[TERM_SIGNALS_KEY].items()}
        return out

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> DemoFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_demo(path: str | os.PathLike, demo: str | int) -> dict[str, Any]:
    with DemoFile(path) as f:
        return f.read_demo(demo)
