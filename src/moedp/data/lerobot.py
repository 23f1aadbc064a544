"""Import a local LeRobot dataset (format v3.0) into our robomimic-layout hdf5.

A v3 folder (what `LeRobotDataset` writes and the Hub serves)::

    meta/info.json                          codebase_version "v3.0", fps, features, data_path, video_path
    meta/stats.json, meta/tasks.parquet     statistics; task strings (pandas index) -> task_index
    meta/episodes/chunk-*/file-*.parquet    one row per episode: episode_index, length,
                                            data/chunk_index, data/file_index,
                                            videos/<key>/{chunk_index, file_index, from_timestamp,
                                                          to_timestamp}
    data/chunk-*/file-*.parquet             one row per frame, many episodes per file: episode_index,
                                            frame_index, timestamp, action, observation.state, ...
    videos/<key>/chunk-*/file-*.mp4         many episodes per file, back to back (AV1 by default)

Feature -> hdf5 key (override with `key_map`):

    observation.state                 -> obs/state                (T, D) float
    observation.environment_state     -> obs/environment_state
    observation.<name>                -> obs/<name, dots as _>
    observation.images.<cam> (video or image) -> obs/<cam>_image (T, H, W, 3) uint8, resized to `image_size`
    action                            -> actions                  (T, A)
    next.reward / next.done           -> rewards / dones when present (else 0 / 1 on the last step)

Episode frames are decoded with PyAV (its wheel carries FFmpeg with an AV1 decoder) and
matched to rows by time: frame i of an episode is the one at from_timestamp + i / fps.
LeRobot has no subtask labels and no simulator state: every step gets subtask 0 of a single
subtask "episode", unless `subtask_column` names a per-frame column holding the labels (text, or
integers: `task_index` takes its names from meta/tasks.parquet, other integer columns become
subtask_<i>), and `states` is (T, 0). The episode's task strings go into env_args.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from moedp.data.hdf5 import DatasetError, DatasetWriter

INFO_FILE = "meta/info.json"
SUPPORTED_MAJOR = "v3"
ACTION_FEATURE = "action"
SUBTASK_NAMES = ["episode"]
IMAGE_FEATURE_PREFIX = "observation.images."
# LeRobot's own features that are bookkeeping, not observations
INDEX_FEATURES = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


def read_parquet(path: str | os.PathLike, columns: Sequence[str] | None = None):
    """pyarrow.parquet.read_table; a truncated or corrupted file is a DatasetError naming it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=None if columns is None else list(columns))
    except (pa.ArrowException, OSError) as err:
        raise DatasetError(_unreadable(path, err)) from None


def parquet_columns(path: str | os.PathLike) -> list[str]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return list(pq.read_schema(path).names)
    except (pa.ArrowException, OSError) as err:
        raise DatasetError(_unreadable(path, err)) from None


def _unreadable(path: str | os.PathLike, err: Exception) -> str:
    text = str(err)
    first_line = (text.splitlines() or [type(err).__name__])[0]
    detail = "no parquet footer" if "magic bytes not found" in text else first_line
    return f"{path}: not a readable parquet file, truncated or corrupted? ({detail[:200]})"


def is_lerobot_folder(path: str | os.PathLike) -> bool:
    return Path(path).is_dir() and (Path(path) / INFO_FILE).is_file()


def default_key(feature: str) -> str:
    """Our hdf5 obs key for a LeRobot observation feature."""
    if feature.startswith(IMAGE_FEATURE_PREFIX):
        return feature[len(IMAGE_FEATURE_PREFIX) :].replace(".", "_") + "_image"
    return feature.removeprefix("observation.").replace(".", "_")


class LeRobotFolder:
    """The metadata of one local v3 dataset, checked on open; messages name file and key."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        info_path = self.root / INFO_FILE
        if not info_path.is_file():
            raise DatasetError(
                f"{info_path}: not found; expected a LeRobot v3 dataset folder "
                f"(meta/info.json, meta/episodes/, data/, videos/)"
            )
        try:
            self.info = json.loads(info_path.read_text())
        except json.JSONDecodeError as err:
            raise DatasetError(f"{info_path}: not valid JSON ({err})") from None
        version = str(self.info.get("codebase_version", ""))
        if not version.startswith(SUPPORTED_MAJOR + "."):
            raise DatasetError(
                f"{info_path}: codebase_version {version or None!r}, expected 'v3.0' (LeRobot dataset "
                f"format v3); convert older datasets with LeRobot's convert_dataset_v21_to_v30"
            )
        for key in ("fps", "features", "data_path"):
            if key not in self.info:
                raise DatasetError(
                    f"{info_path}: missing key {key!r}; a v3 info.json "
                    "has fps, features, data_path, video_path"
                )
        self.info_path = info_path
        self.fps = float(self.info["fps"])
        self.features: dict[str, dict] = self.info["features"]
        self.episodes = self._read_episodes()
        self.tasks = self._read_tasks()

    # -- metadata -----------------------------------------------------------------------------------
    def feature(self, key: str) -> dict:
        if key not in self.features:
            raise DatasetError(
                f"{self.info_path}: feature {key!r} not in 'features'; the dataset has "
                f"{sorted(k for k in self.features if k not in INDEX_FEATURES)}"
            )
        return self.features[key]

    @property
    def camera_features(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") in ("video", "image")]

    @property
    def lowdim_features(self) -> list[str]:
        return [
            k
            for k, f in self.features.items()
            if k.startswith("observation.") and f.get("dtype") not in ("video", "image", "string")
        ]

    def _read_episodes(self) -> list[dict[str, Any]]:
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise DatasetError(
                f"{self.root / 'meta' / 'episodes'}: no chunk-*/file-*.parquet; expected the v3 "
                "episodes metadata"
            )
        rows = []
        for path in files:
            table = read_parquet(path)
            columns = set(table.column_names)
            missing = [
                c
                for c in ("episode_index", "length", "data/chunk_index", "data/file_index")
                if c not in columns
            ]
            if missing:
                raise DatasetError(f"{path}: missing column(s) {missing}; expected v3 episodes metadata")
            keep = [
                c for c in table.column_names if not c.startswith("stats/")
            ]  # per-episode stats: not needed
            rows.extend(table.select(keep).to_pylist())
        return sorted(rows, key=lambda r: r["episode_index"])

    def _read_tasks(self) -> dict[int, str]:
        path = self.root / "meta" / "tasks.parquet"
        if not path.is_file():
            return {}
        table = read_parquet(path)
        text = [
            c
            for c in table.column_names
            if c != "task_index" and str(table.schema.field(c).type) in ("string", "large_string")
        ]
        if "task_index" not in table.column_names or not text:
            raise DatasetError(
                f"{path}: expected a task_index column and the task strings (index or 'task' column), "
                f"found {table.column_names}"
            )
        return dict(zip(table["task_index"].to_pylist(), table[text[0]].to_pylist()))

    def data_file(self, episode: Mapping[str, Any]) -> Path:
        return self.root / self.info["data_path"].format(
            chunk_index=int(episode["data/chunk_index"]), file_index=int(episode["data/file_index"])
        )

    def video_file(self, key: str, episode: Mapping[str, Any]) -> Path:
        if not self.info.get("video_path"):
            raise DatasetError(f"{self.info_path}: feature {key!r} is a video but 'video_path' is null")
        for column in (
            f"videos/{key}/chunk_index",
            f"videos/{key}/file_index",
            f"videos/{key}/from_timestamp",
        ):
            if column not in episode:
                raise DatasetError(
                    f"{self.root / 'meta' / 'episodes'}: missing column {column!r} for video feature {key!r}"
                )
        return self.root / self.info["video_path"].format(
            video_key=key,
            chunk_index=int(episode[f"videos/{key}/chunk_index"]),
            file_index=int(episode[f"videos/{key}/file_index"]),
        )


class _DataFiles:
    """Frame tables of the data parquet files, read once each (episodes share files)."""

    def __init__(self, columns: Sequence[str]):
        self.columns = list(columns)
        self._path: Path | None = None
        self._table = None

    def episode(self, path: Path, episode_index: int, length: int) -> dict[str, np.ndarray]:
        import pyarrow.compute as pc

        if path != self._path:
            if not path.is_file():
                raise DatasetError(f"{path}: data file not found (from info.json data_path)")
            names = set(parquet_columns(path))
            missing = [c for c in (*self.columns, "episode_index", "frame_index") if c not in names]
            if missing:
                raise DatasetError(f"{path}: missing column(s) {missing}; the file has {sorted(names)}")
            self._table = read_parquet(path, [*self.columns, "episode_index", "frame_index"])
            self._path = path
        rows = self._table.filter(pc.equal(self._table["episode_index"], episode_index))
        rows = rows.sort_by("frame_index")
        if rows.num_rows != length:
            raise DatasetError(
                f"{path}: episode {episode_index} has {rows.num_rows} rows, "
                f"meta/episodes says length {length}"
            )
        return {c: _column_array(rows[c], f"{path}: column {c!r}") for c in self.columns}


def policy_features(
    folder: str | os.PathLike,
    lowdim: Mapping[str, int],
    cameras: Sequence[str],
    key_map: Mapping[str, str] | None = None,
    action_dim: int = -1,
    subtask_column: str | None = None,
) -> tuple[list[str], list[str]]:
    """(camera features, low-dim features) behind a policy's keys, checked before any conversion: a
    policy key (or its data.key_map target) must be the `default_key` of a feature, sizes that are
    not -1 must match, and so must policy.action_dim. Errors name the option and list what the
    dataset offers."""
    meta = LeRobotFolder(folder)
    key_map = dict(key_map or {})
    by_key = {default_key(f): f for f in (*meta.camera_features, *meta.lowdim_features)}
    offered = ", ".join(f"{k} ({f})" for k, f in by_key.items()) or "no observation.* features"

    def feature_of(option: str, key: str, kind: str, features: list[str]) -> str:
        file_key = key_map.get(key, key)
        via = f" (data.key_map: {file_key!r})" if file_key != key else ""
        if file_key not in by_key or by_key[file_key] not in features:
            raise DatasetError(
                f"{meta.info_path}: {option} key {key!r}{via} is not one of this dataset's {kind}; "
                f"it offers {offered}"
            )
        return by_key[file_key]

    camera_features = [
        feature_of("policy.encoder.cameras", k, "cameras", meta.camera_features) for k in cameras
    ]
    lowdim_features = []
    for key, dim in lowdim.items():
        feature = feature_of("policy.encoder.lowdim", key, "low-dim features", meta.lowdim_features)
        size = int(np.prod(meta.features[feature].get("shape") or [1]))
        if dim != -1 and dim != size:
            raise DatasetError(
                f"{meta.info_path}: policy.encoder.lowdim[{key!r}] is {dim}, feature {feature!r} has "
                f"shape {meta.features[feature].get('shape')} (-1 reads it from the data)"
            )
        lowdim_features.append(feature)
    action_size = int(np.prod(meta.feature(ACTION_FEATURE).get("shape") or [1]))
    if action_dim != -1 and action_dim != action_size:
        raise DatasetError(
            f"{meta.info_path}: policy.action_dim is {action_dim}, feature 'action' has shape "
            f"{meta.features[ACTION_FEATURE].get('shape')}"
        )
    if subtask_column is not None and subtask_column not in meta.features:
        raise DatasetError(
            f"{meta.info_path}: data.subtask_column {subtask_column!r} is not in 'features'; the dataset "
            f"has {sorted(meta.features)}"
        )
    return camera_features, lowdim_features


def _subtask_labels(
    meta: LeRobotFolder, column: str, episodes: Sequence[Mapping[str, Any]]
) -> tuple[list[str], dict[int, np.ndarray]]:
    """(subtask names, per-episode labels) from the per-frame `column` of the data files."""
    import pyarrow.compute as pc

    values: dict[int, list] = {}
    by_file: dict[Path, list[int]] = {}
    for episode in episodes:
        by_file.setdefault(meta.data_file(episode), []).append(int(episode["episode_index"]))
    for path, indices in by_file.items():
        if not path.is_file():
            raise DatasetError(f"{path}: data file not found (from info.json data_path)")
        if column not in parquet_columns(path):
            raise DatasetError(f"{path}: missing column {column!r} (data.subtask_column)")
        table = read_parquet(path, [column, "episode_index", "frame_index"])
        for index in indices:
            rows = table.filter(pc.equal(table["episode_index"], index)).sort_by("frame_index")
            values[index] = [
                v[0] if isinstance(v, list) and len(v) == 1 else v for v in rows[column].to_pylist()
            ]
    cells = [v for episode in values.values() for v in episode]
    if all(isinstance(v, str) for v in cells):
        names = list(dict.fromkeys(cells))  # first appearance order
        lookup = {name: i for i, name in enumerate(names)}
        return names, {i: np.array([lookup[v] for v in vs], dtype=np.int64) for i, vs in values.items()}
    bad = [v for v in cells if isinstance(v, bool) or not isinstance(v, int) or v < 0]
    if bad:
        raise DatasetError(
            f"{meta.root}: data.subtask_column {column!r}: expected text or non-negative integer "
            f"labels per frame, found {bad[0]!r}"
        )
    count = max(cells) + 1
    if column == "task_index" and all(i in meta.tasks for i in range(count)):
        names = [meta.tasks[i] for i in range(count)]
    else:
        names = [f"subtask_{i}" for i in range(count)]
    return names, {i: np.asarray(vs, dtype=np.int64) for i, vs in values.items()}


def _column_array(column, where: str) -> np.ndarray:
    """A parquet column of scalars or fixed-size lists -> (T,) or (T, D) numpy."""
    values = column.to_pylist()
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: expected numbers or equal-length number lists per row") from None
    return array


class _VideoReader:
    """Sequential decoding of one mp4 shared by many episodes; reopens (and seeks) only when
    an episode starts before the current position."""

    def __init__(self, path: Path, size: tuple[int, int]):
        self.path, self.size = path, size
        self._container = self._frames = None
        self._pending = None  # (time, frame) decoded but not yet consumed
        self._position = float("inf")

    def _open(self, start: float) -> None:
        import av

        self.close()
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: video file not found (from info.json video_path)")
        try:
            self._container = av.open(str(self.path))
            stream = self._container.streams.video[0]
        except (av.FFmpegError, IndexError) as err:
            raise DatasetError(f"{self.path}: cannot be opened as a video ({err})") from None
        stream.thread_type = "AUTO"
        if start > 0 and stream.time_base is not None:
            self._container.seek(int(start / stream.time_base), stream=stream, backward=True)
        self._frames = ((float(f.pts * f.time_base), f) for f in self._container.decode(stream))
        self._pending, self._position = None, start

    def episode(self, start: float, length: int, fps: float) -> np.ndarray:
        """The `length` frames at start + i / fps, as (length, H, W, 3) uint8 at `size` (H, W)."""
        if self._frames is None or start < self._position:
            self._open(start)
        height, width = self.size
        out = np.zeros((length, height, width, 3), dtype=np.uint8)
        seen = np.zeros(length, dtype=bool)
        half = 0.5 / fps
        while True:
            item = self._pending or next(self._frames, None)
            self._pending = None
            if item is None:
                break
            time, frame = item
            index = int(round((time - start) * fps))
            if time < start - half:
                continue
            if index >= length:
                self._pending = item  # the next episode's first frame
                break
            out[index] = frame.to_ndarray(format="rgb24", width=width, height=height)
            seen[index] = True
        self._position = start + length / fps
        if not seen.all():
            raise DatasetError(
                f"{self.path}: found {seen.sum()} of the {length} frames expected from "
                f"t={start:.3f} s at {fps:g} fps (first missing: frame {int(np.argmin(seen))})"
            )
        return out

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
        self._container = self._frames = None


def _decode_image_cells(column: np.ndarray | list, size: tuple[int, int], where: str) -> np.ndarray:
    """`image` features: PNG/JPEG bytes in the parquet ({"bytes", "path"} structs)."""
    import io

    from PIL import Image

    frames = []
    for cell in column:
        data = cell.get("bytes") if isinstance(cell, dict) else None
        if not data:
            raise DatasetError(f"{where}: expected embedded image bytes per row")
        image = Image.open(io.BytesIO(data)).convert("RGB").resize((size[1], size[0]), Image.BILINEAR)
        frames.append(np.asarray(image, dtype=np.uint8))
    return np.stack(frames)


def convert(
    folder: str | os.PathLike,
    out: str | os.PathLike,
    image_size: tuple[int, int] = (84, 84),
    key_map: Mapping[str, str] | None = None,
    cameras: Sequence[str] | None = None,
    lowdim: Sequence[str] | None = None,
    episodes: Sequence[int] | None = None,
    subtask_column: str | None = None,
    progress: bool = False,
) -> Path:
    """Write `out` (atomically) from the LeRobot v3 dataset in `folder`; returns `out`.

    cameras / lowdim: LeRobot feature names to import (None: every camera / every low-dim
    observation feature). key_map: LeRobot feature -> our obs key (default `default_key`).
    episodes: episode indices to import (None: all). subtask_column: per-frame column of subtask
    labels (None: one subtask, "episode").
    """
    import pyarrow.parquet as pq

    meta = LeRobotFolder(folder)
    action = meta.feature(ACTION_FEATURE)
    cameras = list(meta.camera_features if cameras is None else cameras)
    lowdim = list(meta.lowdim_features if lowdim is None else lowdim)
    for key in (*cameras, *lowdim):
        meta.feature(key)
    if not cameras and not lowdim:
        raise DatasetError(
            f"{meta.info_path}: no observation features to import; expected observation.* keys"
        )
    names = {key: (key_map or {}).get(key, default_key(key)) for key in (*cameras, *lowdim)}
    extra = [c for c in ("next.reward", "next.done") if c in meta.features]
    image_columns = [k for k in cameras if meta.features[k]["dtype"] == "image"]
    data = _DataFiles([ACTION_FEATURE, *lowdim, *extra])
    selected = (
        meta.episodes
        if episodes is None
        else [e for e in meta.episodes if e["episode_index"] in set(episodes)]
    )
    if not selected:
        raise DatasetError(f"{meta.root}: no episodes selected (the dataset has {len(meta.episodes)})")
    subtask_names, labels = SUBTASK_NAMES, {}
    if subtask_column is not None:
        meta.feature(subtask_column)
        subtask_names, labels = _subtask_labels(meta, subtask_column, selected)
    readers: dict[Path, _VideoReader] = {}
    env_args = {
        "env_name": meta.info.get("robot_type") or "lerobot",
        "type": None,
        "env_kwargs": {},
        "source": {
            "format": "lerobot",
            "codebase_version": meta.info["codebase_version"],
            "path": str(meta.root),
            "fps": meta.fps,
            "robot_type": meta.info.get("robot_type"),
            "features": names,
            "action_names": action.get("names"),
            "tasks": [meta.tasks[i] for i in sorted(meta.tasks)],
            "subtask_column": subtask_column,
        },
    }
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(selected), desc="lerobot -> hdf5", dynamic_ncols=True)
    try:
        with DatasetWriter(out, env_args, subtask_names) as writer:
            for episode in selected:
                index, length = int(episode["episode_index"]), int(episode["length"])
                path = meta.data_file(episode)
                frames = data.episode(path, index, length)
                obs = {names[k]: frames[k].reshape(length, -1) for k in lowdim}
                if image_columns:
                    cells = _image_cells(pq, path, index, image_columns)
                    for k in image_columns:
                        obs[names[k]] = _decode_image_cells(cells[k], image_size, f"{path}: column {k!r}")
                for k in cameras:
                    if k in image_columns:
                        continue
                    video = meta.video_file(k, episode)
                    reader = readers.setdefault(video, _VideoReader(video, tuple(image_size)))
                    obs[names[k]] = reader.episode(
                        float(episode[f"videos/{k}/from_timestamp"]), length, meta.fps
                    )
                dones = (
                    frames["next.done"].astype(np.int64)
                    if "next.done" in frames
                    else np.zeros(length, np.int64)
                )
                dones[-1] = 1
                writer.add_demo(
                    {
                        "obs": obs,
                        "actions": frames[ACTION_FEATURE].reshape(length, -1),
                        "rewards": frames.get("next.reward", np.zeros(length)).reshape(length),
                        "dones": dones,
                        "states": np.zeros((length, 0)),
                        "subtask": labels.get(index, np.zeros(length, np.int64)),
                    }
                )
                if bar is not None:
                    bar.update(1)
    finally:
        for reader in readers.values():
            reader.close()
        if bar is not None:
            bar.close()
    return Path(out)


def _image_cells(pq, path: Path, episode_index: int, columns: list[str]) -> dict[str, list]:
    import pyarrow.compute as pc

    table = read_parquet(path, [*columns, "episode_index", "frame_index"])
    rows = table.filter(pc.equal(table["episode_index"], episode_index)).sort_by("frame_index")
    return {c: rows[c].to_pylist() for c in columns}
